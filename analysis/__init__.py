"""Trial analysis: load trial files, compute the metrics of docs/metrics.md, report them."""

from analysis.loader import Trial, TrialLoadError, load_trial
from analysis.metrics import MetricParams

__all__ = ["MetricParams", "Trial", "TrialLoadError", "load_trial"]
