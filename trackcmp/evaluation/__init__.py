"""The shared evaluator: one protocol, the same windows and the same scores for every tracker.

* :mod:`.protocol`  which windows are scored (shown / blanked frames, split by time, defaults);
* :mod:`.masks`     visible, predictable-space and occluded masks; object footprints;
* :mod:`.background` static structure (simulator map or background estimate) for the headline dynamic-cell score;
* :mod:`.episodes`  hidden-object episodes (an object seen, then wholly invisible for k frames) and their scores;
* :mod:`.scoring`   per-frame counts, F1 with bootstrap intervals, AP, Brier, reliability;
* :mod:`.runner`    runs trackers through the Tracker protocol and scores them;
* :mod:`.results`   versioned JSON results and example arrays, atomic writes;
* :mod:`.registry`  builds trackers from names such as ``kalman`` or ``module:Class=ARG``.
"""

from .protocol import EvaluationConfig, WindowPlan, plan_windows, sensor_moves, split_frames
from .results import SCHEMA_VERSION, ResultsFormatError, load_examples, load_results, save_results
from .runner import TrackerFailure, TrackerOutputError, evaluate

__all__ = [
    "EvaluationConfig",
    "WindowPlan",
    "plan_windows",
    "sensor_moves",
    "split_frames",
    "evaluate",
    "TrackerOutputError",
    "TrackerFailure",
    "save_results",
    "load_results",
    "load_examples",
    "ResultsFormatError",
    "SCHEMA_VERSION",
]
