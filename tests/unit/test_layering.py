"""The layers, enforced on every import statement of the product (also imports inside functions).

    control/      the mathematics and every decision: imports only itself (and numpy, scipy, OpenCV)
    vision/       frames → bearings: control and itself
    drivers/      hardware behind small interfaces: control and itself, never the simulator
    sim_backend/  the simulated robot, camera and campaigns: control, vision, drivers and itself
    runtime/      the processes and tools: everything above; the only package that speaks Zenoh
    bench/        benchmarks: anything in the product, never the tests

See docs/architecture.md.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PRODUCT = ("control", "vision", "drivers", "sim_backend", "runtime", "bench")
MIDDLEWARE = ("zenoh",)
BUS = ("can", "cantools")

FORBIDDEN: dict[str, tuple[str, ...]] = {
    "control": ("vision", "drivers", "sim_backend", "runtime", "bench", "tests", *MIDDLEWARE, *BUS),
    "vision": ("drivers", "sim_backend", "runtime", "bench", "tests", *MIDDLEWARE, *BUS),
    "drivers": ("vision", "sim_backend", "runtime", "bench", "tests", *MIDDLEWARE),
    "sim_backend": ("runtime", "bench", "tests", *MIDDLEWARE),
    "runtime": ("bench", "tests"),
    "bench": ("tests", *MIDDLEWARE),
}


def imported_packages(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, alias.name.split(".")[0]) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module.split(".")[0]))
    return out


def violations(package: str) -> list[str]:
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, top in imported_packages(path):
            if top in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {top}")
    return bad


@pytest.mark.parametrize("package", PRODUCT)
def test_no_import_crosses_a_layer(package: str) -> None:
    assert violations(package) == []


def test_the_checker_sees_imports_inside_functions(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("import math\n\ndef f():\n    from sim_backend.render import Renderer\n    import zenoh.shm\n")
    assert imported_packages(src) == [(1, "math"), (4, "sim_backend"), (5, "zenoh")]
