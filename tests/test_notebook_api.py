"""The notebook API: load_trial, analyse, load_trials; plots without global state."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pandas as pd
import pytest

from analysis import TrialResult, TwipError, analyse, load_trial, load_trials
from analysis.report import METRIC_FIELDS

from .conftest import ROOT, SAMPLES


def test_load_trials_gives_one_numeric_row_per_trial() -> None:
    df = load_trials(SAMPLES)
    n_files = len(list(SAMPLES.glob("*.mcap")))
    assert len(df) + len(df.attrs["errors"]) == n_files and len(df) >= 10
    assert pd.api.types.is_numeric_dtype(df["payload_g"])
    assert pd.api.types.is_numeric_dtype(df["trial_index"])
    assert set(METRIC_FIELDS) <= set(df.columns)
    bump = df[(df.scenario == "speed_bump") & (df.payload_g == 20)]
    assert len(bump) >= 4 and bump["peak_pitch_deg"].notna().all()


def test_missing_file_raises_a_twip_error_naming_it() -> None:
    with pytest.raises(TwipError, match=r"missing\.mcap"):
        load_trial("missing.mcap")


def test_analyse_returns_a_frozen_typed_result() -> None:
    path = next(iter(sorted(SAMPLES.glob("*speed_bump_20g_lqr_t01.mcap"))))
    trial = load_trial(path)
    res = analyse(trial)
    assert isinstance(res, TrialResult)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.recovery_s = 1.0  # type: ignore[misc]
    assert res.meta.payload_g == 20 and res.peak_pitch_deg is not None
    row = res.as_dict()
    assert row["file"] == str(path) and row["payload_g"] == 20
    assert list(row)[-1] == "warnings" and isinstance(row["warnings"], list)
    for frame in (trial.telemetry, trial.events, trial.pose, trial.commands):
        assert isinstance(frame, pd.DataFrame)
    assert not trial.telemetry.empty and "kind" in trial.events.columns


def test_importing_plots_leaves_matplotlib_alone() -> None:
    # dict.items reads the raw values: rcParams["backend"] itself would resolve the
    # backend (and import pyplot)
    code = (
        "import sys, matplotlib; before = dict(dict.items(matplotlib.rcParams)); "
        "import analysis.plots; "
        "assert dict(dict.items(matplotlib.rcParams)) == before, 'rcParams changed'; "
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_plots_are_figures_and_drawing_leaves_rcparams_alone() -> None:
    import matplotlib
    from matplotlib.figure import Figure

    from analysis.metrics import MetricParams
    from analysis.plots import pitch_figure, trial_plots

    path = next(iter(sorted(SAMPLES.glob("*speed_bump_20g_lqr_t01.mcap"))))
    trial = load_trial(path)
    res = analyse(trial)
    before = dict(matplotlib.rcParams)
    assert isinstance(pitch_figure(trial, res, MetricParams()), Figure)
    svgs = trial_plots(trial, res, MetricParams())
    assert svgs["pitch"].startswith("<svg") and "pitch" in svgs["pitch"]
    assert dict(matplotlib.rcParams) == before
