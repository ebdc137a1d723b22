"""Trial analysis: load trial files, compute the metrics of docs/metrics.md, report them.

The notebook API:

    from analysis import load_trial, analyse, load_trials
    trial = load_trial("trials/x.mcap")      # Trial: telemetry, events, pose, commands, meta
    result = analyse(trial)                   # TrialResult: every metric, frozen
    df = load_trials("trials/")               # DataFrame: one row per trial
"""

from analysis.loader import Trial, load_trial
from analysis.metrics import MetricParams
from analysis.trial_metrics import TrialResult, analyse
from analysis.trials import load_trials
from recorder.errors import TrialLoadError, TwipError

__all__ = [
    "MetricParams",
    "Trial",
    "TrialLoadError",
    "TrialResult",
    "TwipError",
    "analyse",
    "load_trial",
    "load_trials",
]
