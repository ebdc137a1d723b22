"""The stated bound on what 25 Hz telemetry costs holds (docs/metrics.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

# the study runs the simulator and the analysis together, so it lives with the
# benchmarks (no library package may import both)
sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
from accuracy_study import study


def test_sampling_cost_at_25_hz_is_within_the_stated_bound() -> None:
    cases = {(c.source, c.rate_hz): c for c in study(trials=3, rates=(25.0, 5.0), seed=3)}
    c25 = cases[("telemetry", 25.0)]
    assert np.abs(c25.peak_vs_est_deg).max() <= 0.25
    assert np.abs(c25.recovery_vs_est_s).max() <= 0.05
    # and the bound is not vacuous: 5 Hz telemetry does cost more
    c5 = cases[("telemetry", 5.0)]
    assert np.abs(c5.recovery_vs_est_s).max() > np.abs(c25.recovery_vs_est_s).max()
