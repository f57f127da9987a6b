"""Gain tuning: an Optuna search over any numeric scenario fields, every candidate judged on a set
of cases (starts, references, disturbance scalings, model draws) against constraints such as the
drive's U_max, resumable in its folder, the reported candidates verified one refinement finer."""

from wmrsab.tune.run import NoFeasibleCandidate, Outcome, run, tune
from wmrsab.tune.spec import TuneSpec, from_dict, load_spec

__all__ = ["NoFeasibleCandidate", "Outcome", "TuneSpec", "from_dict", "load_spec", "run", "tune"]
