"""The plant interface every pneuarm plant implements (testbed, arm, the MPC's model plant).

A plant has axes, each driven by one pneumatic actuator; ``pneuarm.sim.loop.run_loop`` drives
any plant the same way:

    plant.reset(x0, rng)                   at rest at the axis positions x0
    ys = plant.measure()                   one Measurement per axis (sensor noise applied)
    ctx = plant.control_state()            positions, velocities, moment arms, gravity
    plant.advance(n, u)                    hold per-axis inputs for n physics substeps
    row = plant.trace_row()                the plant's Trace columns after the substeps

Events act through the plant's own API (``set_push``, ``set_hand``, the testbed's shaker);
see ``pneuarm.sim.events``.

A plant that steps a MuJoCo model also exposes it as ``model`` and ``data``
(``mujoco.MjModel``, ``mujoco.MjData``): ``pneuarm run --video`` (``pneuarm.sim.render``),
``pneuarm view`` (``pneuarm.sim.viewer``) and the recording's geometry read them (its camera
``front``, if it has one, frames videos and the viewer); nothing in the loop needs them.

A plant may carry ``timing`` (``pneuarm.params.TimingParams``): the loop then delays its
controllers' outputs (docs/fidelity.md); without it the loop is the ideal one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import mujoco
import numpy as np

from pneuarm.params import ActuatorParams
from pneuarm.signals import Measurement, PlantInfo


@dataclass(frozen=True)
class Axis:
    """One actuated axis: its name (the Trace's column prefix), unit, range and actuator."""

    name: str
    unit: str  # "m" (a piston or cart) or "rad" (an arm joint)
    lo: float  # usable range, in ``unit``
    hi: float
    actuator: ActuatorParams


class ControlState(NamedTuple):
    """The plant's state as the axis adapters see it at a controller tick (all per axis)."""

    q: np.ndarray  # positions (m or rad)
    q_dot: np.ndarray  # velocities
    moment_arms: np.ndarray  # d(stroke)/d(q): 1 on a linear axis, m/rad on a joint
    gravity: np.ndarray  # generalised gravity load g(q) the feedforward can cancel (N or N m)


class Plant(Protocol):
    """What ``run_loop``, the recorder and the environment need of a plant."""

    name: str
    axes: tuple[Axis, ...]
    consts: tuple  # per axis: the actuator's compiled constants (valve limits, areas)
    states: np.ndarray  # per axis: the chamber state (pneuarm.pneumatics.cylinder layout)
    input: str  # "voltage": advance takes valve voltages; "force": force references
    state_columns: tuple[str, ...]  # names of trace_row()'s entries
    frame_sites: tuple[str, ...]  # sites whose world positions a 3-D recording shows
    substeps_per_s: float

    def info(self, axis: int, dt_s: float, at: np.ndarray | None = None) -> PlantInfo:
        """What a controller of ``axis`` may know (design model at configuration ``at``)."""
        ...

    def reset(self, x0: Sequence[float], rng: np.random.Generator) -> None:
        """At rest at axis positions ``x0``; ``rng`` drives the sensor noise."""
        ...

    def measure(self) -> list[Measurement]:
        ...

    def control_state(self) -> ControlState:
        ...

    def advance(self, n_substeps: int, u: np.ndarray) -> None:
        ...

    def trace_row(self) -> tuple[float, ...]:
        ...

    def site_positions(self) -> np.ndarray:
        """World positions of ``frame_sites`` now, (k, 3)."""
        ...


class SitePushes:
    """Pushes at link sites, for a plant on a MuJoCo model (``model``, ``data``).

    A push is a world-frame force at the site of a link (``_push_site``: link -> site id, on the
    body ``_push_body[link]``), written into ``qfrc_applied`` through ``mj_applyFT`` before each
    ``advance``; the compiled ticks apply the same forces the same way
    (``pneuarm.sim.events.PushProgram`` reads ``pushes``, ``_pushed``, ``push_force_n``). The
    plant sets those three in ``reset`` and says which links it has in ``check_link``.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    _push_site: dict[str, int]
    _push_body: dict[str, int]
    pushes: dict[str, np.ndarray]
    _pushed: bool  # qfrc_applied holds pushes
    push_force_n: float  # the summed magnitude of the pushes acting now (the trace's push_n)

    def check_link(self, link: str) -> None:
        """Raise a ``ValueError`` naming ``link`` unless the plant has it."""
        raise NotImplementedError

    def push_point(self, link: str) -> tuple[int, int]:
        """(site id, body id) where a push on ``link`` acts (pneuarm.sim.compiled's pushes)."""
        self.check_link(link)
        return int(self._push_site[link]), int(self._push_body[link])

    def set_push(self, link: str, force_world_n: np.ndarray | None) -> None:
        """A force (world frame, N) at the site of ``link``; None ends it."""
        self.check_link(link)
        if force_world_n is None:
            self.pushes.pop(link, None)
        else:
            self.pushes[link] = np.asarray(force_world_n, float)

    def apply_pushes(self) -> None:
        """Write the pushes into ``qfrc_applied`` (``advance`` does it before its substeps)."""
        d = self.data
        if not self.pushes and not self._pushed:
            return
        self._pushed = bool(self.pushes)
        d.qfrc_applied[:] = 0.0
        for link, f in sorted(self.pushes.items()):  # one order (the compiled pushes')
            mujoco.mj_applyFT(self.model, d, f, np.zeros(3), d.site_xpos[self._push_site[link]],
                              self._push_body[link], d.qfrc_applied)
