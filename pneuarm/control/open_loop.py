"""Open-loop valve voltage: the 'reference' is the voltage schedule itself (Fig. 13 tests)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from pneuarm.control.base import Controller, Measurement, Reference, register
from pneuarm.params import ParamSet, param


@dataclass(frozen=True)
class OpenLoopParams(ParamSet):
    """No feedback: the valve voltage is the reference signal's value."""

    _name: ClassVar[str] = "controller"
    rate_hz: float = param(1000.0, "Hz", "voltage updates at the fast tick", 1.0, 5000.0)


@register("open-loop")
class OpenLoop(Controller):
    """Applies ``ref(t)`` as the valve voltage (clipped to the valve's range by the plant)."""

    output = "voltage"
    Params = OpenLoopParams

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        return float(ref(t))
