"""What the firmware's telemetry rate costs in the metrics, measured against the simulator.

For seeded speed-bump trials the simulator logs, every 1 ms, the true pitch
and the firmware's Kalman estimate. The peak deviation and the recovery time
are computed (same definitions, same onset: the true first contact) on

- the true pitch at 1 kHz (the reference),
- the Kalman estimate at 1 kHz (the estimator's cost alone),
- the estimate sampled at the telemetry rate (what a trial file holds).

    python benchmarks/accuracy_study.py --trials 10 --rates 25,50,100,200

Results are in docs/metrics.md; the bound they support is the one
`twip-report` warns about (MetricParams.low_rate_hz).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from analysis import metrics as M
from sim import kernel as K
from sim.batch import trial_seed
from sim.robot import SimRobot, TrialSetup


@dataclass(frozen=True)
class Case:
    source: str
    rate_hz: float
    peak_err_deg: list[float]  # against the true pitch
    recovery_err_s: list[float]
    censored: int
    peak_vs_est_deg: list[float]  # against the 1 kHz estimate: the sampling's own cost
    recovery_vs_est_s: list[float]


def _metrics(
    t: np.ndarray, th: np.ndarray, t0: float, p: M.MetricParams
) -> tuple[float | None, float | None]:
    ref = M.baseline(t, th, t0, p)
    if ref is None:
        return None, None
    pk = M.peak_deviation(t, th, t0, ref, p)
    if pk is None:
        return None, None
    rec = M.recovery(t, th, t0, pk, p)
    return pk.magnitude_deg, rec.recovery_s


def study(
    trials: int = 10,
    rates: tuple[float, ...] = (25, 50, 100, 200),
    seed: int = 1,
    controller: str = "lqr",
    payload_g: float = 20.0,
) -> list[Case]:
    p = M.MetricParams()
    rows: dict[
        tuple[str, float], tuple[list[float], list[float], list[int], list[float], list[float]]
    ] = {}
    for i in range(trials):
        setup = TrialSetup("speed_bump", controller, payload_g, seed=trial_seed(seed, i))
        r = SimRobot(setup, fine_log=True)
        r.advance_to(r.scenario.duration_s)
        assert r.fine is not None
        fine = np.array(r.fine)
        t, truth, est = fine[:, 0], fine[:, 1], fine[:, 2]
        t0 = float(r.x[K.EV_CONTACT])
        pk_ref, rec_ref = _metrics(t, truth, t0, p)
        if pk_ref is None:
            continue
        pk_est, rec_est = _metrics(t, est, t0, p)
        variants = [("estimate", 1000.0, t, est)]
        for hz in rates:
            step = round(1000 / hz)
            variants.append(("telemetry", hz, t[::step], est[::step]))
        for name, hz, tt, th in variants:
            pk, rec = _metrics(tt, th, t0, p)
            pe, re_, cens, pse, rse = rows.setdefault((name, hz), ([], [], [0], [], []))
            if pk is not None:
                pe.append(pk - pk_ref)
                if pk_est is not None:
                    pse.append(pk - pk_est)
            if rec is not None and rec_ref is not None:
                re_.append(rec - rec_ref)
            if rec is not None and rec_est is not None:
                rse.append(rec - rec_est)
            elif (rec is None) != (rec_ref is None):
                cens[0] += 1
    return [Case(k[0], k[1], v[0], v[1], v[2][0], v[3], v[4]) for k, v in rows.items()]


def table(cases: list[Case]) -> str:
    lines = [
        "| series | rate Hz | peak vs truth ° mean (max abs) | recovery vs truth s mean "
        "(max abs) | peak vs 1 kHz estimate ° max abs | recovery vs 1 kHz estimate s max "
        "abs | censoring changed |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        pe = np.array(c.peak_err_deg)
        re_ = np.array(c.recovery_err_s)
        lines.append(
            f"| {c.source} | {c.rate_hz:g} | {pe.mean():+.2f} ({np.abs(pe).max():.2f}) | "
            f"{re_.mean():+.3f} ({np.abs(re_).max():.3f}) | "
            f"{np.abs(c.peak_vs_est_deg).max():.2f} | {np.abs(c.recovery_vs_est_s).max():.3f} | "
            f"{c.censored} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--rates", default="25,50,100,200")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--controller", default="lqr")
    a = ap.parse_args(argv)
    rates = tuple(float(x) for x in a.rates.split(","))
    print(table(study(a.trials, rates, a.seed, a.controller)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
