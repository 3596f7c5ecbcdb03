"""The product stands alone: no source or doc file cites the team's desk outside the repository.

A clone has no copy of that desk (the team's shared directory) beside it. What the code relies on from there
is restated in the project's own docs: the paper's conventions and misprints in docs/paper-corrections.md, the
test machine's CAN facts in docs/can.md and runtime/netns.py. Every text file of the checkout is scanned
(binary files and the directories .gitignore excludes are skipped).
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Split so that this file does not match itself.
FORBIDDEN = (
    "../" + "shared",
    "shared/" + "conventions",
    "shared/" + "testing",
    "conventions" + ".md",  # a bare citation of the desk's file; the project's copy is docs/paper-corrections.md
)

# Files that still cite the desk, relative to the repository root. Remove an entry once its citations are gone
# (the second test fails until then, so this list only shrinks).
KNOWN_EXCEPTIONS: tuple[str, ...] = ()

SKIP_DIRS = {".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache"}
SKIP_TOP_DIRS = {"build", "dist", "out"}  # build outputs, ignored by .gitignore


def skipped(rel: Path) -> bool:
    parts = rel.parts
    if parts and parts[0] in SKIP_TOP_DIRS:
        return True
    return any(p in SKIP_DIRS or p.endswith(".egg-info") for p in parts[:-1])


def text_files() -> list[Path]:
    out = []
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if not path.is_file() or skipped(rel):
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        out.append(rel)
    return out


def citations(rel: Path) -> list[str]:
    """``line: text`` of every line of the file that mentions a forbidden string."""
    lines = (ROOT / rel).read_text(encoding="utf-8").splitlines()
    return [f"{n}: {line.strip()}" for n, line in enumerate(lines, 1) if any(s in line for s in FORBIDDEN)]


def test_the_scan_sees_the_checkout() -> None:
    files = {f.as_posix() for f in text_files()}
    assert {"README.md", "pyproject.toml", "control/camera_map.py", "docs/paper-corrections.md"} <= files
    assert not any(f.startswith((".venv/", ".git/")) or "/__pycache__/" in f for f in files)
    assert citations(Path("tests/unit/test_self_contained.py")) == []  # the strings above are split


def test_no_file_cites_the_desk() -> None:
    found = {f.as_posix(): c for f in text_files() if (c := citations(f))}
    new = {f: c for f, c in found.items() if f not in KNOWN_EXCEPTIONS}
    listing = "\n".join(f"{f}:{line}" for f, c in sorted(new.items()) for line in c)
    assert not new, f"restate what is needed in the project's own docs (docs/paper-corrections.md):\n{listing}"


def test_known_exceptions_still_need_their_entry() -> None:
    stale = [f for f in KNOWN_EXCEPTIONS if not (ROOT / f).is_file() or not citations(Path(f))]
    assert not stale, f"no citation left in {stale}: remove them from KNOWN_EXCEPTIONS"
