"""`twip-report`: analyse trial files; a condition table, JSON, CSV."""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields
from pathlib import Path
from typing import Any

from analysis.loader import TrialLoadError
from analysis.metrics import MetricParams
from analysis.report import METRIC_FIELDS, analyse_file, build_report

EPILOG = """\
examples:
  twip-report trials/*.mcap
  twip-report trials/ --json report.json --csv trials.csv
  twip-report trials/*.mcap --json - --band-deg 1.5 --hold-s 0.3

exit status: 0 every file analysed, 1 some failed (named in 'errors'), 2 usage error.
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # exit 2 with one line, as argparse does
        self.exit(2, f"{self.prog}: {message}\n")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = _Parser(
        prog="twip-report",
        description="Analyse TWIP trial files (MCAP): peak pitch, recovery, PWM asymmetry, "
        "path error, success; statistics per condition; LQR vs PID.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("files", nargs="+", type=Path, help="trial files or folders of them")
    ap.add_argument("--json", dest="json_out", help="write the JSON report to PATH ('-': stdout)")
    ap.add_argument("--csv", dest="csv_out", type=Path, help="one row per trial")
    ap.add_argument("--jobs", type=int, default=1, help="processes to analyse with (1)")
    ap.add_argument(
        "--per-trial",
        action="store_true",
        help="print the per-trial table (default when at most 20 files)",
    )
    g = ap.add_argument_group("metric parameters (SPEC §4 defaults)")
    for f in fields(MetricParams):
        g.add_argument(
            f"--{f.name.replace('_', '-')}",
            type=float,
            default=f.default,
            metavar="X",
            help=f"(default {f.default})",
        )
    return ap.parse_args(argv)


def expand(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out.extend(sorted(p.rglob("*.mcap")))
        else:
            out.append(p)
    return out


def _one(args: tuple[Path, MetricParams]) -> tuple[dict[str, Any] | None, dict[str, str] | None]:
    path, params = args
    try:
        return analyse_file(path, params).entry, None
    except TrialLoadError as e:
        return None, {"file": str(path), "error": str(e)}
    except Exception as e:
        return None, {"file": str(path), "error": f"could not analyse: {type(e).__name__}: {e}"}


def run(paths: list[Path], params: MetricParams, jobs: int = 1) -> dict[str, Any]:
    work = [(p, params) for p in paths]
    if jobs > 1 and len(work) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            results = list(ex.map(_one, work, chunksize=max(1, len(work) // (4 * jobs))))
    else:
        results = [_one(w) for w in work]
    entries = [e for e, _ in results if e is not None]
    errors = [err for _, err in results if err is not None]
    return build_report(entries, errors, params)


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _pm(m: dict[str, Any], nd: int = 2) -> str:
    if not m or m.get("mean") is None:
        return "-"
    s = f"{m['mean']:.{nd}f}"
    if m.get("std") is not None:
        s += f" ± {m['std']:.{nd}f}"
    return s


def table(rows: list[list[str]], header: list[str]) -> str:
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w[i]) for i, h in enumerate(header))]
    lines.append("  ".join("-" * x for x in w))
    lines += ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    return "\n".join(lines)


def render_terminal(rep: dict[str, Any], per_trial: bool) -> str:
    out = io.StringIO()
    if per_trial and rep["trials"]:
        rows = [
            [
                Path(e["file"]).name,
                _fmt(e["success"]),
                _fmt(e["peak_pitch_deg"]),
                _fmt(e["recovery_s"]),
                _fmt(e["recovery_from_peak_s"]),
                _fmt(e["pwm_loaded_increase_pct"], 1),
                _fmt(e["path_error_mean_cm"]),
                _fmt(e["telemetry_rate_hz"], 1),
                _fmt(e["lost_frames"]),
            ]
            for e in rep["trials"]
        ]
        out.write(
            table(
                rows,
                [
                    "trial",
                    "ok",
                    "peak °",
                    "recovery s",
                    "from peak s",
                    "PWM +%",
                    "path cm",
                    "rate Hz",
                    "lost",
                ],
            )
            + "\n\n"
        )
    rows = []
    for c in rep["conditions"]:
        m = c["metrics"]
        rows.append(
            [
                c["scenario"],
                _fmt(c["payload_g"]),
                c["controller"],
                f"{c['successes']}/{c['n']}",
                _pm(m["peak_pitch_deg"]),
                _pm(m["recovery_s"]),
                _pm(m["recovery_from_peak_s"]),
                _pm(m["pwm_loaded_increase_pct"], 1),
                _pm(m["path_error_mean_cm"]),
            ]
        )
    if rows:
        out.write(
            table(
                rows,
                [
                    "scenario",
                    "payload g",
                    "controller",
                    "success",
                    "peak pitch °",
                    "recovery s",
                    "from peak s",
                    "PWM inc %",
                    "path err cm",
                ],
            )
            + "\n"
        )
    if rep["comparisons"]:
        rows = [
            [
                c["scenario"],
                _fmt(c["payload_g"]),
                _fmt(c["lqr_mean"]),
                _fmt(c["pid_mean"]),
                _fmt(c["ratio_pid_over_lqr"]),
                _fmt(c["welch_p"], 4),
                f"{c['lqr_successes']} / {c['pid_successes']}",
            ]
            for c in rep["comparisons"]
        ]
        out.write("\nLQR vs PID, recovery time from onset (mean, s)\n")
        out.write(
            table(
                rows,
                [
                    "scenario",
                    "payload g",
                    "LQR",
                    "PID",
                    "PID/LQR",
                    "Welch p",
                    "successes LQR / PID",
                ],
            )
            + "\n"
        )
    for e in rep["errors"]:
        out.write(f"error: {e['file']}: {e['error']}\n")
    return out.getvalue()


def write_csv(rep: dict[str, Any], path: Path) -> None:
    cols = [
        "file",
        "scenario",
        "payload_g",
        "payload_side",
        "controller",
        "trial_index",
        "success",
        "tip_over",
        "recovered",
        *METRIC_FIELDS,
        "warnings",
    ]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for e in rep["trials"]:
            w.writerow(
                [
                    "; ".join(e["warnings"])
                    if c == "warnings"
                    else ("" if e.get(c) is None else e.get(c))
                    for c in cols
                ]
            )


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    params = MetricParams(**{f.name: getattr(a, f.name) for f in fields(MetricParams)})
    paths = expand(a.files)
    if not paths:
        print("twip-report: no trial files found", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rep = run(paths, params, max(1, a.jobs))
    el = time.perf_counter() - t0
    to_stdout = a.json_out == "-"
    text = render_terminal(rep, a.per_trial or len(paths) <= 20)
    print(text, file=sys.stderr if to_stdout else sys.stdout, end="")
    if a.json_out:
        blob = json.dumps(rep, indent=2, allow_nan=False, default=str)
        if to_stdout:
            print(blob)
        else:
            Path(a.json_out).write_text(blob + "\n")
    if a.csv_out:
        write_csv(rep, a.csv_out)
    print(
        f"twip-report: {len(rep['trials'])} analysed, {len(rep['errors'])} failed in {el:.2f} s",
        file=sys.stderr,
    )
    return 1 if rep["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
