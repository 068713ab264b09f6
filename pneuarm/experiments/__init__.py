"""The compliance benchmark suite (§4.1): bandwidth, sine tracking, output impedance, release.

``run_experiment(name, controller, overrides, operating_point, out_dir)`` runs one test and
returns a :class:`Result` whose ``metrics`` a sweep tabulates; ``experiments()`` lists them.
"""

from pneuarm.experiments.base import Result, Setup
from pneuarm.experiments.operating_points import OPERATING_POINTS, OperatingPoint
from pneuarm.experiments.registry import experiments, run_experiment

__all__ = ["OPERATING_POINTS", "OperatingPoint", "Result", "Setup", "experiments",
           "run_experiment"]
