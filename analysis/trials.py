"""Many trials at once: find the files, analyse each, one table.

    from analysis import load_trials
    df = load_trials("trials/")           # one row per trial
    df.groupby(["scenario", "payload_g", "controller"])["recovery_s"].describe()

Each row holds the trial's metadata (`payload_g`, `trial_index` as numbers)
and every metric of the report (docs/report.md), `None`/NaN where a metric
does not apply. Files that could not be analysed are not rows: they are in
`df.attrs["errors"]`, each `{"file", "error"}`.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.trial_metrics import METRIC_FIELDS, TrialResult, analyse
from recorder.contract import TRIAL_KEYS
from recorder.errors import TrialFileError


def expand(paths: Iterable[str | Path]) -> list[Path]:
    """Folders become the `*.mcap` files under them (sorted); files stay as given."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.rglob("*.mcap")))
        else:
            out.append(p)
    return out


def analyse_file(path: str | Path, params: MetricParams | None = None) -> TrialResult:
    """Load and analyse one file; a `TrialFileError` (naming the file) when it cannot be."""
    return analyse(load_trial(path), params)


def load_trials(
    folder_or_paths: str | Path | Iterable[str | Path], params: MetricParams | None = None
) -> pd.DataFrame:
    """One row per trial of a folder (searched recursively) or a list of files."""
    if isinstance(folder_or_paths, str | Path):
        folder_or_paths = [folder_or_paths]
    rows: list[dict[str, Any]] = []
    errors: list[dict[str, str]] = []
    for path in expand(folder_or_paths):
        try:
            rows.append(analyse_file(path, params).as_dict())
        except TrialFileError as e:
            errors.append({"file": str(path), "error": e.reason})
    df = pd.DataFrame.from_records(rows, columns=_columns())
    for col in ("payload_g", "trial_index", "lost_frames"):
        df[col] = pd.to_numeric(df[col])
    df.attrs["errors"] = errors
    return df


def _columns() -> list[str]:
    return ["file", *TRIAL_KEYS, "success", "tip_over", "recovered", *METRIC_FIELDS, "warnings"]
