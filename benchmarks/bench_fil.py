"""Firmware in the loop against the Python firmware model: the speed bump at 20 g, same seeds.

Both runs share everything but the firmware: the physics, the sensors' noise
(the same seed draws the same numbers), the trial-to-trial variation, the
operator's script. One exception, pinned: the model varies its drive speed
from the seed (+/-8 % on `v_drive`), the sketch drives at a constant
0.10 m/s, so the model's `v_drive` is set for its varied speed to come out at
0.10 m/s too (a faster robot climbs the bump sooner, which moves the PWM
surge of going over it into or out of the PWM window). One run is `SimRobot`
(the Python model of the firmware at 1 kHz), the other `FilRobot` (the real
sketch under simavr, its UART carrying the script's commands). Figures from
the ground truth, measured the same way for both, from the obstacle's first
contact:

- peak pitch: the largest |pitch - baseline| within 5 s (baseline: the mean
  pitch over the second before contact),
- recovery: from contact until |pitch - baseline| stays within max(2 deg, 2 %
  of the peak) for 0.5 s,
- PWM: mean |duty| (counts) over the 2 s after contact, and the peak of its
  100 ms moving mean (a single 10 ms sample's peak is the gyro noise's),

and the firmware run's real-time ratio (simulated s per wall s; `twip-sim
serve --firmware` needs >= 1). Agreement target: the mean over the seeds of
each figure within 25 % (each seed's differences are printed too). Run with
`python benchmarks/bench_fil.py [seeds...]`; needs `make -C firmware sketch fil`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim import kernel as K
from sim.fil import ROOT, check_firmware
from sim.fil_kernel import warm_up
from sim.fil_robot import FilRobot
from sim.params import RobotParams
from sim.robot import SimRobot, TrialSetup

ELF = ROOT / "firmware" / "build" / "twip_robot.elf"
SKETCH_V_DRIVE = 0.10  # m/s, twip_robot.ino's V_DRIVE


@dataclass
class Figures:
    peak_deg: float
    recovery_s: float | None
    pwm_mean: float
    pwm_peak: float
    rtf: float


def run(robot: SimRobot, duration: float) -> Figures:
    t, th, pwm = [], [], []
    t0 = time.perf_counter()
    while robot.t_s < duration - 1e-9:
        robot.advance_to(robot.t_s + 0.01)
        t.append(robot.t_s)
        th.append(math.degrees(float(robot.x[K.TH])))
        pwm.append(0.5 * (abs(float(robot.x[K.PWM_L])) + abs(float(robot.x[K.PWM_R]))))
    rtf = duration / (time.perf_counter() - t0)
    ta, tha, pwma = np.array(t), np.array(th), np.array(pwm)
    c = float(robot.x[K.EV_CONTACT])
    assert c > 0, "no contact with the bump"
    base = float(tha[(ta >= c - 1.0) & (ta < c)].mean())
    win = (ta >= c) & (ta <= c + 5.0)
    dev = np.abs(tha - base)
    peak = float(dev[win].max())
    band, hold = max(2.0, 0.02 * peak), 0.5
    rec = None
    tw, dw = ta[win], dev[win]
    for i in range(len(tw)):
        later = (tw >= tw[i]) & (tw <= tw[i] + hold)
        if tw[i] + hold <= tw[-1] and np.all(dw[later] <= band):
            rec = float(tw[i] - c)
            break
    pw = (ta >= c) & (ta <= c + 2.0)
    smooth = np.convolve(pwma, np.ones(10) / 10, mode="same")
    return Figures(peak, rec, float(pwma[pw].mean()), float(smooth[pw].max()), rtf)


def pct(a: float, b: float) -> float:
    return 100.0 * (a - b) / b


def main(seeds: tuple[int, ...] = (1, 2, 3)) -> dict[str, float]:
    fw = check_firmware(ELF)
    warm_up()
    SimRobot(TrialSetup("speed_bump", payload_g=20, seed=0)).advance_to(0.1)  # JIT warm
    worst = 0.0
    rtfs = []
    sums: dict[str, list[float]] = {}
    print(
        "FIL vs Python firmware model, speed_bump 20 g (figures from the ground truth; "
        "contended machines make the real-time ratio noisy)"
    )
    print(f"{'seed':>4} {'figure':<14} {'Python model':>13} {'firmware':>10} {'diff':>8}")
    for seed in seeds:
        setup = TrialSetup("speed_bump", payload_g=20, seed=seed)
        dur = 12.0
        n = float(np.random.default_rng(seed).standard_normal())  # the seed's v_drive draw
        pinned = RobotParams(v_drive=SKETCH_V_DRIVE / (1.0 + 0.08 * n))
        py = run(SimRobot(setup, pinned), dur)
        fil_robot = FilRobot(setup, fw)
        try:
            fil = run(fil_robot, dur)
        finally:
            fil_robot.close()
        rtfs.append(fil.rtf)
        rows = [
            ("peak pitch deg", py.peak_deg, fil.peak_deg),
            ("recovery s", py.recovery_s, fil.recovery_s),
            ("PWM mean", py.pwm_mean, fil.pwm_mean),
            ("PWM peak 100ms", py.pwm_peak, fil.pwm_peak),
        ]
        for name, a, b in rows:
            if a is None or b is None:
                print(f"{seed:>4} {name:<14} {a!s:>13} {b!s:>10} {'n/a':>8}")
                worst = math.inf
                sums.setdefault(name, [math.nan, math.nan])
                continue
            d = pct(b, a)
            sums.setdefault(name, [0.0, 0.0])
            sums[name][0] += a
            sums[name][1] += b
            print(f"{seed:>4} {name:<14} {a:>13.2f} {b:>10.2f} {d:>+7.1f}%")
        print(f"{seed:>4} {'real time x':<14} {py.rtf:>13.0f} {fil.rtf:>10.2f}")
    for name, (a, b) in sums.items():
        d = pct(b, a)
        worst = max(worst, abs(d))
        print(f"mean {name:<14} {a / len(seeds):>13.2f} {b / len(seeds):>10.2f} {d:>+7.1f}%")
    print(
        f"firmware in the loop: largest difference of the means {worst:.1f} % (target <= 25 %) "
        f"[{'ok' if worst <= 25 else 'MISSED'}]; real-time ratio {min(rtfs):.2f}-"
        f"{max(rtfs):.2f}x (serve needs >= 1) [{'ok' if min(rtfs) >= 1 else 'MISSED'}]"
    )
    return {"worst_pct": worst, "fil_rtf_min": min(rtfs)}


if __name__ == "__main__":
    main(tuple(int(s) for s in sys.argv[1:]) or (1, 2, 3))
