"""`twip-report`: analyse trial files; a condition table, JSON, CSV."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.pool import parallel_map
from analysis.report import analyse, build_report, finite, write_csv
from analysis.terminal import render_terminal
from analysis.trials import campaign_plans, count_once, expand
from recorder.errors import ConfigError, TrialFileError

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
    ap.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="processes to analyse with (default: one per core while each gets 16 files; "
        "fewer files: this process alone)",
    )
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


_Result = tuple[dict[str, Any] | None, dict[str, str] | None, dict[str, str] | None]


def _one(args: tuple[Path, MetricParams, bool]) -> _Result:
    """Analyse one file (in a worker process): (entry, error, plots)."""
    path, params, want_plots = args
    try:
        trial = load_trial(path)
        a = analyse(trial, params)
        row, plots = a.as_dict(), None
        if want_plots:
            from analysis.plots import trial_plots

            try:  # a plot that fails costs the plot, not the trial
                plots = trial_plots(trial, a, params)
            except Exception as e:
                row["warnings"].append(f"plots not drawn: {type(e).__name__}: {e}")
        return row, None, plots
    except TrialFileError as e:
        return None, {"file": str(path), "error": e.reason}, None
    except Exception as e:
        err = f"could not analyse: {type(e).__name__}: {e}"
        return None, {"file": str(path), "error": err}, None


def _died(w: tuple[Path, MetricParams, bool], exc: BaseException) -> _Result:
    err = f"could not analyse: the worker process failed: {exc!r}"
    return None, {"file": str(w[0]), "error": err}, None


def run(
    paths: list[Path],
    params: MetricParams,
    jobs: int | None = None,
    plots: dict[str, dict[str, str]] | None = None,
    progress: bool = False,
    given: list[Path] | None = None,
) -> dict[str, Any]:
    """Analyse files (across `jobs` processes, default one per core); fills `plots` by file
    when given.

    A trial recorded twice (the same `trial_id`) is counted once; the
    `campaign.json` of the folders `given` (or of the files' folders) gives
    each condition's planned trials."""
    work = [(p, params, plots is not None) for p in paths]
    results = parallel_map(_one, work, _died, jobs, progress)
    entries = count_once([e for e, _, _ in results if e is not None])
    errors = [err for _, err, _ in results if err is not None]
    planned, bad = campaign_plans(given if given is not None else paths)
    errors += bad
    if plots is not None:
        for row, _, pl in results:
            if row is not None and pl is not None:
                plots[row["file"]] = pl
    return build_report(entries, errors, params, planned or None)


# metric parameters that must be > 0 (the others >= 0); every one finite
_POSITIVE = {"onset_window_s", "onset_threshold_deg", "window_s", "steady_s", "band_deg"}
_POSITIVE |= {"hold_s", "tip_deg", "pwm_min_counts"}


def _opt(name: str) -> str:
    return "--" + name.replace("_", "-")


def validate(a: argparse.Namespace) -> MetricParams:
    """Every option checked before any work: a ConfigError naming the option."""
    for f in fields(MetricParams):
        v = getattr(a, f.name)
        if not math.isfinite(v):
            raise ConfigError(f"{_opt(f.name)}: must be a finite number (got {v})")
        if v <= 0 if f.name in _POSITIVE else v < 0:
            need = "> 0" if f.name in _POSITIVE else ">= 0"
            raise ConfigError(f"{_opt(f.name)}: must be {need} (got {v:g})")
    for lo, hi in (
        ("baseline_to_s", "baseline_from_s"),
        ("pwm_before_to_s", "pwm_before_from_s"),
        ("pwm_after_from_s", "pwm_after_to_s"),
    ):
        if getattr(a, lo) >= getattr(a, hi):
            raise ConfigError(f"{_opt(hi)}: must be greater than {_opt(lo)} (an empty window)")
    if a.jobs is not None and a.jobs < 1:
        raise ConfigError(f"--jobs: must be >= 1 (got {a.jobs})")
    outs = [("--json", a.json_out if a.json_out != "-" else None), ("--csv", a.csv_out)]
    for opt, path in outs:
        if path is not None:
            _writable_file(opt, Path(path))
    if a.html_out is not None and a.html_out.exists() and not a.html_out.is_dir():
        raise ConfigError(f"--html {a.html_out}: exists and is not a folder")
    for opt, path in (("--html", a.html_out), ("--rerun", a.rerun_out)):
        if path is not None:
            _writable_file(opt, path)
    return MetricParams(**{f.name: getattr(a, f.name) for f in fields(MetricParams)})


def _writable_file(opt: str, path: Path) -> None:
    if path.is_dir() and opt in ("--json", "--csv"):
        raise ConfigError(f"{opt} {path}: is a folder, not a file")
    parent = next((q for q in path.absolute().parents if q.exists()), Path("/"))
    if opt in ("--json", "--csv") and not path.absolute().parent.is_dir():
        raise ConfigError(f"{opt} {path}: folder {path.absolute().parent} does not exist")
    if not parent.is_dir():
        raise ConfigError(f"{opt} {path}: {parent} is not a folder")
    target = path if path.exists() else parent
    if not os.access(target, os.W_OK):
        raise ConfigError(f"{opt} {path}: {target} is not writable")


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        params = validate(a)
    except ConfigError as e:
        print(f"twip-report: {e}", file=sys.stderr)
        return 2
    paths = expand(a.files)
    if not paths:
        print("twip-report: no trial files found", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    plots: dict[str, dict[str, str]] | None = {} if a.html_out else None
    rep = run(paths, params, a.jobs, plots, progress=True, given=a.files)
    el = time.perf_counter() - t0
    to_stdout = a.json_out == "-"
    text = render_terminal(rep, a.per_trial or len(paths) <= 20)
    print(text, file=sys.stderr if to_stdout else sys.stdout, end="")
    if a.json_out:
        blob = json.dumps(finite(rep), indent=2, allow_nan=False, default=str)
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
