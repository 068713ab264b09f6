"""Physical invariants checked during every run, and the errors that stop a run.

The compiled kernel (``plants/kernel.py``) checks the invariants after every substep and, on
the first one broken, stops and returns its code (numba cannot raise a Python exception with
fields); the plant turns the code into an :class:`InvariantViolation`. The checks and their
bounds are in ``pneumatics.cylinder.check_actuator`` (per actuator) and the kernel (loops and
assembly branches of a linkage).
"""

from __future__ import annotations

import math

OK = 0
FINITE = 1
PISTON_POSITION = 2
MASS = 3
PRESSURE = 4
TEMPERATURE = 5
LOOP_RESIDUAL = 6
ASSEMBLY_BRANCH = 7

NAMES = {FINITE: "finite state", PISTON_POSITION: "piston position", MASS: "chamber mass",
         PRESSURE: "chamber pressure", TEMPERATURE: "chamber temperature",
         LOOP_RESIDUAL: "loop residual", ASSEMBLY_BRANCH: "assembly branch"}
UNITS = {FINITE: "", PISTON_POSITION: "m", MASS: "kg", PRESSURE: "Pa", TEMPERATURE: "K",
         LOOP_RESIDUAL: "m", ASSEMBLY_BRANCH: "rad"}


class SimulationDiverged(RuntimeError):
    """The state left the physical domain (NaN/inf); carries the time it happened."""


class InvariantViolation(SimulationDiverged):
    """A physical invariant broke during a run.

    Attributes
    ----------
    invariant : its name (``NAMES``), e.g. "chamber pressure".
    t_s : simulated time of the substep that broke it, s.
    value : the offending value (unit in the message).
    detail : where (actuator, chamber, joint) and the bound it broke.
    """

    def __init__(self, invariant: str, t_s: float, value: float, detail: str,
                 unit: str = "") -> None:
        self.invariant, self.t_s, self.value, self.detail = invariant, t_s, value, detail
        shown = f"{exact(value)} {unit}".rstrip() if math.isfinite(value) else str(value)
        super().__init__(f"invariant {invariant!r} broken at t = {t_s:.4f} s: {shown} ({detail})")


def exact(x: float) -> str:
    """``x`` with 6 significant digits where they are exact, else with as many as it takes to
    read back the same float (up to 17): a value that broke a bound by round-off must not be
    shown equal to the bound (issue 26: "293.15 K (allowed [293.1, ...])")."""
    short = f"{x:.6g}"
    return short if float(short) == x else repr(float(x))


def violation(code: int, t_s: float, value: float, detail: str) -> InvariantViolation:
    """The exception for kernel status ``code`` (one of the constants above)."""
    if code not in NAMES:
        raise ValueError(f"invariant code {code}: unknown (known: {sorted(NAMES)})")
    return InvariantViolation(NAMES[code], t_s, value, detail, UNITS[code])
