"""Axis adapters: how a 1-DoF controller's units meet a plant axis (the loop's middle layer).

``AxisAdapter`` is the identity (the testbed: the controller sees the cart in m and commands
the piston force in N; on a joint its effort is a torque, turned into the piston force by the
moment arm). ``PistonAdapter`` lets a controller command the piston force directly. ``JointAdapter`` runs the controller in joint units (§6.3): position =
angle (rad), force = torque (N m), mass = the joint's inertia (eq. 105); it feeds the gravity
torque g(θ) forward (and with ``"full"`` the cross-joint terms of eq. 105), and can refresh the
controller's model while running (LTV). The loop turns the returned effort into a piston force
through the plant's moment arm (eq. 106).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pneuarm.control.base import Controller
from pneuarm.plants.base import ControlState
from pneuarm.signals import Measurement, PlantInfo, Reference

FEEDFORWARD = ("none", "gravity", "full")
# An adapter in the compiled ticks (``compiled_row``, pneuarm.sim.compiled): the effort a joint
# adapter measures from the pressures (else the measurement's, NaN: eq. 9 in the controller),
# gravity fed forward, the cylinder's areas and the atmosphere (for eq. 9), the piston force
A_JOINT, A_GRAVITY, A_AREA_A, A_AREA_B, A_P_ATM, A_PISTON = range(6)  # = the effort itself
# a valve-area output (the loop fills these: the valve inverse of the cylinder, §3.4.1)
A_VALVE_AREA, A_U_OFF, A_U_MIN, A_U_MAX, A_A_MAX = range(6, 11)
ADAPTER_SIZE = 11


class AxisAdapter:
    """Identity: the controller's units are the axis's."""

    feedforward = "none"

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.tau_ff = 0.0

    def reset(self, plant, j: int, x0: np.ndarray, dt_s: float) -> PlantInfo:
        """Set the controller up for axis ``j`` of ``plant`` (at rest at ``x0``)."""
        self.plant, self.j, self.dt = plant, j, dt_s
        self.info = plant.info(j, dt_s)
        self.controller.reset(self.info)
        return self.info

    def step(self, t: float, y: Measurement, ref: Reference, ctx: ControlState,
             other_ref_acc: float = 0.0) -> float:
        """The controller's command for this period."""
        return self.controller.step(t, y, ref)

    def finish_compiled(self, t: float, ctx: ControlState) -> float:
        """The command of a step at ``t`` that the compiled ticks began and handed back
        (pneuarm.sim.loop.ClosedLoop.run_compiled): finished by the controller."""
        return self.controller.finish_compiled(t)

    def piston_force(self, effort: float, ctx: ControlState) -> float:
        """The piston force reference for the command ``effort`` (eq. 106 on a joint)."""
        return effort / ctx.moment_arms[self.j]

    def compiled_row(self) -> np.ndarray | None:
        """What the compiled ticks do in place of ``step`` and ``piston_force`` (``A_*``),
        or None where they cannot (then the axis's controller steps in Python)."""
        return np.zeros(ADAPTER_SIZE)


class PistonAdapter(AxisAdapter):
    """The controller commands the piston force itself (N), whatever the axis's units."""

    def piston_force(self, effort: float, ctx: ControlState) -> float:
        return effort

    def compiled_row(self) -> np.ndarray | None:
        row = np.zeros(ADAPTER_SIZE)
        row[A_PISTON] = 1.0
        return row


class JointAdapter(AxisAdapter):
    """A 1-DoF controller on an arm joint (angles in rad, torques in N m)."""

    def __init__(self, controller: Controller, feedforward: str = "gravity",
                 model_update_s: float = 0.0) -> None:
        if feedforward not in FEEDFORWARD:
            raise ValueError(f"feedforward = {feedforward!r}: must be none, gravity or full")
        if model_update_s and not hasattr(controller, "update_plant"):
            raise ValueError(f"model_update_s = {model_update_s}: controller {controller.name!r} "
                             "has no model to update (only the MPCs do)")
        super().__init__(controller)
        self.feedforward = feedforward
        self.model_update_s = model_update_s

    def reset(self, plant, j: int, x0: np.ndarray, dt_s: float) -> PlantInfo:
        self.plant, self.j, self.dt = plant, j, dt_s
        self.info = self._info(x0)
        self.controller.reset(self.info)
        self.last_update = 0.0
        self.tau_ff = 0.0
        return self.info

    def _info(self, q: np.ndarray) -> PlantInfo:
        # Without feedforward the controller's model carries gravity as the constant stiffness
        # of eq. 105 (θ̈ = (K(g) θ + τ)/I, the thesis's choice); the offset is left to the
        # integral action. With feedforward, g(θ) is cancelled and the model has K = 0.
        info = self.plant.info(self.j, self.dt, at=q)
        return info if self.feedforward == "none" else dataclasses.replace(info, stiffness_n_per_m=0.0)

    def step(self, t: float, y: Measurement, ref: Reference, ctx: ControlState,
             other_ref_acc: float = 0.0) -> float:
        """The joint torque to apply (controller output + feedforward), N m."""
        j = self.j
        if self.model_update_s and t - self.last_update >= self.model_update_s:
            self._refresh(ctx.q)
            self.last_update = t
        ff = 0.0
        if self.feedforward != "none":
            ff = float(ctx.gravity[j])
        if self.feedforward == "full":  # eq. 105's cross-joint terms as a known disturbance
            coriolis, m_jk = self.plant.cross_coupling(j, ctx.q, ctx.q_dot)
            ff += coriolis
            ff += m_jk * other_ref_acc
        c = self.plant.consts[j]  # eq. 9 inline (numba's dispatch of c costs more than this)
        f_piston = y.p_a_pa * c.area_a - y.p_b_pa * c.area_b - c.p_atm * (c.area_a - c.area_b)
        yj = y._replace(f_n=ctx.moment_arms[j] * f_piston - ff)
        self.tau_ff = ff
        return float(self.controller.step(t, yj, ref)) + ff

    def finish_compiled(self, t: float, ctx: ControlState) -> float:
        """``AxisAdapter.finish_compiled`` plus the gravity feedforward (the compiled ticks
        step only adapters without the cross-joint terms or model updates)."""
        ff = float(ctx.gravity[self.j]) if self.feedforward != "none" else 0.0
        self.tau_ff = ff
        return float(self.controller.finish_compiled(t)) + ff

    def compiled_row(self) -> np.ndarray | None:
        """Eq. 9 through the moment arm less the gravity feedforward as the measured effort,
        the feedforward added to the command; not with the cross-joint terms or model
        updates (Python)."""
        if self.feedforward == "full" or self.model_update_s:
            return None
        c = self.plant.consts[self.j]
        row = np.zeros(ADAPTER_SIZE)
        row[A_JOINT], row[A_GRAVITY] = 1.0, self.feedforward == "gravity"
        row[A_AREA_A], row[A_AREA_B], row[A_P_ATM] = c.area_a, c.area_b, c.p_atm
        return row

    def _refresh(self, q: np.ndarray) -> None:
        """LTV: re-linearise the joint's inertia at the current configuration (controllers
        with a model, i.e. the MPCs, set themselves up again keeping their state)."""
        info = self._info(q)
        if abs(info.moving_mass_kg - self.info.moving_mass_kg) > 0.02 * self.info.moving_mass_kg:
            self.controller.update_plant(info)
            self.info = info
