"""The soak's memory summary (bench/soak.py): slope after the warm-up, and a thinned curve for the report."""

from __future__ import annotations

import pytest

from bench.soak import Memory


def test_memory_summary_fits_the_slope_after_the_warmup_and_keeps_a_thinned_curve() -> None:
    m = Memory([(10.0 * k, 100.0 + (0.0 if k < 30 else 0.5 * (k - 30))) for k in range(360)])  # 1 h, 10 s apart
    s = m.summary(warmup_s=300.0)
    assert s["start_mib"] == 100.0 and s["max_mib"] == s["end_mib"] == pytest.approx(100.0 + 0.5 * 329)
    assert s["slope_mib_per_h"] == pytest.approx(0.5 * 360, rel=1e-6)  # 0.5 MiB every 10 s
    curve = s["curve"]
    assert isinstance(curve, list) and 50 <= len(curve) <= 61 and curve[0] == [0.0, 100.0]
    assert Memory([(0.0, 50.0)]).summary(60.0)["slope_mib_per_h"] is None  # too short to fit
