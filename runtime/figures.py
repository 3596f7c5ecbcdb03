"""What every printed figure carries: summary statistics, and the machine it was measured on."""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Iterable

import numpy as np


def stats(values: Iterable[float | None]) -> dict[str, float] | None:
    """mean, median, p90, max (rounded to 4 places) and n of the finite values; None if there are none."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return None
    a = np.asarray(v, dtype=float)
    return {"mean": round(float(a.mean()), 4), "median": round(float(np.median(a)), 4),
            "p90": round(float(np.percentile(a, 90)), 4), "max": round(float(a.max()), 4), "n": len(v)}  # fmt: skip


SOFTWARE = ("rhex-servo", "numpy", "scipy", "opencv-python-headless", "msgspec")
"""The distributions whose versions a campaign's figures depend on (floating point: a release of numpy or
OpenCV can move a run's path by millimetres)."""


def software() -> dict[str, str | None]:
    """The installed version of each of :data:`SOFTWARE` (None where it is not installed)."""
    import importlib.metadata

    out: dict[str, str | None] = {}
    for name in SOFTWARE:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def machine() -> str:
    """Architecture, CPU count, Python version and the 1-minute load average now (how busy the machine was)."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return (f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"load average {load:.2f}")  # fmt: skip
