"""Every metric on synthetic signals whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from analysis import metrics as M
from analysis.report import comparisons, conditions, summary_stats, welch_p

P = M.MetricParams()
FS = 1000.0


def decay_signal(t0: float = 3.0, peak: float = 12.0, tau: float = 0.4, base: float = 1.0):
    """Flat at `base`, a 0.2 s ramp to base + peak, then exponential decay back to base."""
    t = np.arange(0, 12, 1 / FS)
    th = np.full_like(t, base)
    ramp = (t >= t0) & (t < t0 + 0.2)
    th[ramp] = base + peak * (t[ramp] - t0) / 0.2
    after = t >= t0 + 0.2
    th[after] = base + peak * np.exp(-(t[after] - t0 - 0.2) / tau)
    return t, th


def test_peak_and_recovery_of_a_decay_are_exact() -> None:
    t0, peak, tau, base = 3.0, 12.0, 0.4, 1.0
    t, th = decay_signal(t0, peak, tau, base)
    ref = M.baseline(t, th, t0, P)
    assert ref == pytest.approx(base)
    pk = M.peak_deviation(t, th, t0, ref, P)
    assert pk is not None
    assert pk.magnitude_deg == pytest.approx(peak, abs=0.07)
    assert pk.signed_deg > 0 and pk.t_s == pytest.approx(t0 + 0.2, abs=2e-3)
    rec = M.recovery(t, th, t0, pk, P)
    # band = max(2, 0.02 * 12) = 2 deg around the steady level (= base, decay long gone)
    t_rec = t0 + 0.2 + tau * math.log(peak / 2.0)
    assert rec.recovered and rec.band_deg == 2.0
    assert rec.recovery_s == pytest.approx(t_rec - t0, abs=2e-3)
    assert rec.from_peak_s == pytest.approx(t_rec - t0 - 0.2, abs=2e-3)


def test_negative_peak_keeps_its_sign_and_band_scales_with_big_peaks() -> None:
    t, th = decay_signal(peak=-150.0, tau=0.3, base=0.0)
    pk = M.peak_deviation(t, th, 3.0, 0.0, P)
    assert pk is not None and pk.signed_deg == pytest.approx(-150, abs=1)
    rec = M.recovery(t, th, 3.0, pk, P)
    assert rec.band_deg == pytest.approx(0.02 * pk.magnitude_deg)
    assert rec.recovery_s == pytest.approx(0.2 + 0.3 * math.log(150 / 3.0), abs=5e-3)


def test_a_sustained_oscillation_never_recovers() -> None:
    t = np.arange(0, 12, 1 / FS)
    th = np.where(t >= 3, 6 * np.sin(2 * np.pi * 1.5 * (t - 3)), 0.0)
    pk = M.peak_deviation(t, th, 3.0, 0.0, P)
    assert pk is not None
    rec = M.recovery(t, th, 3.0, pk, P)
    assert rec.recovered is False and rec.recovery_s is None and rec.from_peak_s is None
    assert rec.reason


def test_recovery_is_censored_when_the_data_stops_early() -> None:
    t, th = decay_signal()
    keep = t < 5.0
    pk = M.peak_deviation(t[keep], th[keep], 3.0, 1.0, P)
    assert pk is not None
    rec = M.recovery(t[keep], th[keep], 3.0, pk, P)
    assert not rec.recovered and "ends before" in (rec.reason or "")


def test_onset_is_detected_without_an_event() -> None:
    t = np.arange(0, 8, 1 / 25)  # 25 Hz, as the firmware sends
    th = np.where(t >= 4.0, 4.0, 0.5)
    assert M.detect_onset(t, th, P) == pytest.approx(4.0, abs=1e-9)
    # under the threshold: nothing detected
    assert M.detect_onset(t, np.where(t >= 4.0, 2.9, 0.0), P) is None
    # a step early in the first second: by the first full window the median has moved
    assert M.detect_onset(t, np.where(t >= 0.2, 5.0, 0.0), P) is None


def test_noise_at_the_band_edge() -> None:
    t, th = decay_signal(base=0.0)
    rng = np.random.default_rng(0)
    late = t > 6.5
    inside = th.copy()
    inside[late] += rng.uniform(-1.9, 1.9, late.sum())  # inside the 2 deg band: recovers
    pk = M.peak_deviation(t, inside, 3.0, 0.0, P)
    assert pk is not None and M.recovery(t, inside, 3.0, pk, P).recovered
    spiky = th.copy()
    spiky[(t > 4.0) & (np.round(t * FS) % 400 == 0)] = 2.6  # out of band every 0.4 s
    pk = M.peak_deviation(t, spiky, 3.0, 0.0, P)
    assert pk is not None
    assert M.recovery(t, spiky, 3.0, pk, P).recovered is False


@pytest.mark.parametrize("side", ["right", "left"])
def test_pwm_steps_with_known_ratios(side: str) -> None:
    t = np.arange(0, 10, 1 / 25)
    lift = 4.0
    loaded = np.where(t < lift, 100.0, 130.0)
    unloaded = np.where(t < lift, -100.0, -110.0)  # sign is direction: effort is |PWM|
    left, right = (unloaded, loaded) if side == "right" else (loaded, unloaded)
    r = M.pwm_asymmetry(t, left, right, lift, side, P)
    assert r.loaded_increase_pct == pytest.approx(30.0)
    assert r.asymmetry_pct == pytest.approx(100 * (130 / 110 - 1))
    assert r.reasons == ()


def test_pwm_guarded_denominators_give_null_with_a_reason() -> None:
    t = np.arange(0, 10, 1 / 25)
    r = M.pwm_asymmetry(t, np.where(t < 4, 0.0, 3.0), np.where(t < 4, 2.0, 50.0), 4.0, "right", P)
    assert r.loaded_increase_pct is None and r.asymmetry_pct is None
    assert len(r.reasons) == 2 and all("PWM counts" in x for x in r.reasons)


def test_path_error_from_a_known_offset() -> None:
    poly = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    s = np.linspace(0, 1, 50)
    leg1 = np.stack([s * 90 + 5, np.full_like(s, 3.0)], axis=1)  # 3 cm left of leg 1
    leg2 = np.stack([np.full_like(s, 97.0), s * 90 + 5], axis=1)  # 3 cm inside leg 2
    pe = M.path_error(np.vstack([leg1, leg2]), poly)
    assert pe is not None
    assert pe.mean_cm == pytest.approx(3.0) and pe.rms_cm == pytest.approx(3.0)
    assert pe.max_cm == pytest.approx(3.0)
    beyond = M.path_error(np.array([[110.0, 104.0]]), poly)  # past the end: to the endpoint
    assert beyond is not None and beyond.max_cm == pytest.approx(math.hypot(10, 4))


def test_pixel_to_cm_chain() -> None:
    h = np.array([[0.5, 0, -10], [0, 0.5, -20], [0, 0, 1]])
    cm = M.px_to_cm(np.array([20.0, 220.0]), np.array([40.0, 240.0]), homography=h)
    np.testing.assert_allclose(cm, [[0, 0], [100, 100]])
    np.testing.assert_allclose(
        M.px_to_cm(np.array([10.0]), np.array([20.0]), px_per_cm=2.0), [[5, 10]]
    )
    with pytest.raises(ValueError):
        M.px_to_cm(np.array([1.0]), np.array([1.0]))


def test_statistics_match_scipy() -> None:
    v = [1.2, 1.5, 1.1, 1.9, 1.4]
    s = summary_stats(v)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=np.mean(v), scale=stats.sem(v))
    assert s["n"] == 5 and s["mean"] == pytest.approx(np.mean(v))
    assert s["std"] == pytest.approx(np.std(v, ddof=1))
    assert s["ci95_low"] == pytest.approx(lo) and s["ci95_high"] == pytest.approx(hi)
    assert (s["min"], s["max"]) == (1.1, 1.9)
    one = summary_stats([2.0, None])
    assert one["n"] == 1 and one["std"] is None and one["ci95_low"] is None
    a, b = [1.0, 1.2, 1.4, 1.1], [2.9, 2.5, 3.1, 2.8, 2.6]
    assert welch_p(a, b) == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue)
    assert welch_p([1.0], b) is None


def test_conditions_and_comparisons_shape() -> None:
    def e(ctrl: str, rec: float | None, ok: bool) -> dict:
        return {
            "scenario": "speed_bump",
            "payload_g": 20,
            "controller": ctrl,
            "success": ok,
            "recovery_s": rec,
        }

    entries = [
        e("lqr", 1.0, True),
        e("lqr", 1.4, True),
        e("pid", 2.8, True),
        e("pid", 3.0, True),
        e("pid", None, False),
    ]
    cond = conditions(entries)
    assert [(c["controller"], c["n"], c["successes"]) for c in cond] == [
        ("lqr", 2, 2),
        ("pid", 3, 2),
    ]
    assert cond[1]["metrics"]["recovery_s"]["n"] == 2
    (cmp,) = comparisons(entries)
    assert cmp["ratio_pid_over_lqr"] == pytest.approx(2.9 / 1.2)
    assert set(cmp) == {
        "scenario",
        "payload_g",
        "metric",
        "lqr_mean",
        "pid_mean",
        "ratio_pid_over_lqr",
        "welch_p",
        "lqr_n",
        "pid_n",
        "lqr_successes",
        "pid_successes",
        "cohens_d",
        "n_per_group_for_80pct_power",
        "power_reason",
    }
    assert (cmp["lqr_n"], cmp["pid_n"], cmp["pid_successes"]) == (2, 2, 2)
    assert cond[1]["excluded"] == [{"file": None, "reason": "not a success"}]
    # d = |2.9 - 1.2| / pooled SD (0.2 and 0.1414): large, so few trials are needed
    assert cmp["cohens_d"] == pytest.approx(1.7 / math.sqrt((0.08 + 0.02) / 2))
    assert cmp["n_per_group_for_80pct_power"] == 2 and cmp["power_reason"] is None


def test_power_matches_the_textbook_figure() -> None:
    from analysis.report import power_n

    # d = 0.5: 64 per group for 80 % power at alpha 0.05 (Cohen 1988, table 2.4.1)
    _, d, why = power_n([0.0, 1.0], [0.5, 1.5])  # d = 0.5 / 0.7071
    assert d == pytest.approx(0.5 / math.sqrt(0.5)) and why is None
    assert power_n([0.0, 0.5, 1.0], [0.25, 0.75, 1.25])[0] == 64
    assert power_n([1.0, 1.0], [2.0, 2.0])[2] == "zero variance in both groups"
    assert power_n([1.0, 2.0], [1.0, 2.0])[2] == "zero effect: the means are equal"
    assert power_n([1.0], [2.0, 3.0])[0] is None


def test_drive_intervals_and_stop_transient() -> None:
    cmds = [(0.26, "F"), (0.3, "F"), (1.26, "S"), (2.96, "G"), (3.96, "U"), (7.46, "F")]
    assert M.drive_intervals(cmds, 12.0) == [(0.26, 1.26), (7.46, 12.0)]
    t = np.arange(0, 8, 0.04)
    quiet = np.where(t < 1.3, 5.0 * np.sin(8 * t), 0.1)
    assert M.rest_problems(t, quiet, 3.96, [(0.26, 1.26)], None, P) == []
    swing = np.where(t < 2.6, 5.0 * np.sin(8 * t), 0.1)  # still swinging at 1.96 s
    (why,) = M.rest_problems(t, swing, 3.96, [(0.26, 1.26)], None, P)
    assert "before window 1.96-3.76 s overlaps the stop transient" in why
    (why,) = M.rest_problems(t, quiet, 3.96, [(0.26, 1.26), (5.5, 6.0)], None, P)
    assert "after window 4.96-6.96 s overlaps driving (5.50-6.00 s)" in why
    (why,) = M.rest_problems(t, quiet, 3.96, [], 5.0, P)
    assert "load released at 5.00 s" in why


def test_metric_profiles() -> None:
    assert M.profile("speed_bump").disturbance == "obstacle"
    assert M.profile("seesaw").disturbance == "obstacle"
    assert M.profile("payload_pickup").disturbance == "lift"
    assert M.profile("navigation").disturbance == "event"
    free = M.profile("kicked by hand")
    assert free.disturbance == "detected" and not free.known
