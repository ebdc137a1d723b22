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

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.report import METRIC_FIELDS, analyse, build_report
from analysis.trials import expand
from recorder.errors import TrialLoadError

EPILOG = """\
examples:
  twip-report trials/*.mcap
  twip-report trials/ --json report.json --csv trials.csv --html report/ --jobs 2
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
    ap.add_argument(
        "--rerun",
        dest="rerun_out",
        type=Path,
        metavar="OUT",
        help="also convert the files to Rerun recordings: OUT.rrd for one file, "
        "else OUT/<trial>.rrd each",
    )
    ap.add_argument(
        "--html",
        dest="html_out",
        type=Path,
        help="write a report page with plots to DIR/index.html",
    )
    ap.add_argument("--jobs", type=int, default=1, help="processes to analyse with (1)")
    ap.add_argument(
        "--per-trial",
        action="store_true",
        help="print the per-trial table (default when at most 20 files)",
    )
    g = ap.add_argument_group("metric parameters (defaults of docs/metrics.md)")
    for f in fields(MetricParams):
        g.add_argument(
            f"--{f.name.replace('_', '-')}",
            type=float,
            default=f.default,
            metavar="X",
            help=f"(default {f.default})",
        )
    return ap.parse_args(argv)


def _one(
    args: tuple[Path, MetricParams, bool],
) -> tuple[dict[str, Any] | None, dict[str, str] | None, dict[str, str] | None]:
    """Analyse one file (in a worker process): (entry, error, plots)."""
    path, params, want_plots = args
    try:
        trial = load_trial(path)
        a = analyse(trial, params)
        plots = None
        if want_plots:
            from analysis.plots import trial_plots

            plots = trial_plots(trial, a, params)
        return a.as_dict(), None, plots
    except TrialLoadError as e:
        return None, {"file": str(path), "error": e.reason}, None
    except Exception as e:
        err = f"could not analyse: {type(e).__name__}: {e}"
        return None, {"file": str(path), "error": err}, None


def run(
    paths: list[Path],
    params: MetricParams,
    jobs: int = 1,
    plots: dict[str, dict[str, str]] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Analyse files (across `jobs` processes); fills `plots` by file when given."""
    work = [(p, params, plots is not None) for p in paths]
    bar = _Progress(len(work), progress)
    results = []
    if jobs > 1 and len(work) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for r in ex.map(_one, work, chunksize=max(1, len(work) // (8 * jobs))):
                results.append(r)
                bar.step()
    else:
        for w in work:
            results.append(_one(w))
            bar.step()
    bar.done()
    entries = [e for e, _, _ in results if e is not None]
    errors = [err for _, err, _ in results if err is not None]
    if plots is not None:
        for e, _, pl in results:
            if e is not None and pl is not None:
                plots[e["file"]] = pl
    return build_report(entries, errors, params)


class _Progress:
    """A progress bar on stderr when it is a terminal."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.n = total, 0
        self.enabled = enabled and total > 1 and sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def step(self) -> None:
        self.n += 1
        if self.enabled:
            fill = int(30 * self.n / self.total)
            el = time.perf_counter() - self.t0
            sys.stderr.write(
                f"\r[{'#' * fill}{'.' * (30 - fill)}] {self.n}/{self.total} files {el:5.1f} s"
            )
            sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\r" + " " * 60 + "\r")
            sys.stderr.flush()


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
    plots: dict[str, dict[str, str]] | None = {} if a.html_out else None
    rep = run(paths, params, max(1, a.jobs), plots, progress=True)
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
    if a.rerun_out:
        from analysis.rerun_export import export

        good = [Path(t["file"]) for t in rep["trials"]]
        for src, dst, n in export(good, a.rerun_out):
            print(
                f"twip-report: {src.name} -> {dst} ({n['telemetry']} telemetry samples, "
                f"{n['frames']} frames)",
                file=sys.stderr,
            )
    if a.html_out:
        from analysis.html import render

        page = render(rep, plots or {}, a.html_out)
        print(f"twip-report: report page {page}", file=sys.stderr)
    print(
        f"twip-report: {len(rep['trials'])} analysed, {len(rep['errors'])} failed in {el:.2f} s",
        file=sys.stderr,
    )
    return 1 if rep["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
