"""The MPC's own design model as a plant, with friction: the closed loop without MuJoCo.

State ``[x, v, F, Fdot]`` of eq. 60 (F = F_pneu, the force-loop-closed cylinder of eqs. 60-61),
Stribeck-tanh friction of eq. 12 on the cart, semi-implicit Euler at ``dt_sim_s``. Its input is
the force reference (the force loop is inside the model), so ``run_loop`` skips the inner force
loop; pressures are synthesised so that eq. 9 returns F with the rod side at ``p_b_pa``. Used by
the MPC benchmark (``pneuarm bench mpc``) and the QP tests.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pneuarm import arguments as arg
from pneuarm.entity_table import EntityTable
from pneuarm.params import TestbedParams
from pneuarm.plants.base import Axis, ControlState
from pneuarm.plants.force_loop_model import (
    FORCE_LOOP_OMEGA_N_RAD_S,
    FORCE_LOOP_ZETA,
    force_loop_model,
)
from pneuarm.pneumatics.cylinder import actuator_const, friction_force
from pneuarm.signals import Measurement, PlantInfo, axis_columns

RECORDING = EntityTable(
    app_id="pneuarm-model", view="world", view_name="model plant",
    series={"pistons/position_mm": (("x", "x_ref"), ("x", "reference"), 1e3, "piston position (mm)"),
            "forces/piston_n": (("x_f", "x_f_ref"), ("force", "force reference"), 1.0, "piston force (N)")})


class ModelPlant:
    """One axis ``x`` (m) driven by a force reference through the eq. 60 force-loop model."""

    name = "model"
    input = "force"
    state_columns = tuple(c for c in axis_columns("x") if c not in
                          ("x_ref", "x_u", "x_f_ref", "x_cmd", "x_k_max"))
    frame_sites: tuple[str, ...] = ()
    recording = RECORDING

    def __init__(self, params: TestbedParams | None = None, dt_sim_s: float = 2e-4,
                 p_b_pa: float = 3.0e5, friction: bool = True) -> None:
        arg.instance("params", params, TestbedParams, optional=True)
        arg.number("dt_sim_s", dt_sim_s, 0.0, 1e-2, lo_open=True, unit="s")
        arg.number("p_b_pa", p_b_pa, 0.0, lo_open=True, unit="Pa")
        arg.flag("friction", friction)
        self.params = params or TestbedParams()
        self.c = actuator_const(self.params.actuator)
        self.consts = (self.c,)
        self.dt = dt_sim_s
        self.p_b = p_b_pa
        self.friction = friction
        self.a, self.b, self.e = force_loop_model(self.params.moving_mass_kg,
                                                  FORCE_LOOP_OMEGA_N_RAD_S, FORCE_LOOP_ZETA)
        self.axes = (Axis("x", "m", 0.0, self.params.actuator.cylinder.stroke_m, self.params.actuator),)
        self.s = np.zeros(4)
        self.t = 0.0
        self.f_ext = 0.0
        self._unit = np.ones(1)

    @property
    def substeps_per_s(self) -> float:
        return 1.0 / self.dt

    @property
    def states(self) -> np.ndarray:
        """The model state [x, v, F, Fdot] as the one axis's row."""
        return self.s[None, :]

    def info(self, axis: int, dt_s: float, at: np.ndarray | None = None) -> PlantInfo:
        return PlantInfo(actuator=self.params.actuator, moving_mass_kg=self.params.moving_mass_kg,
                         x_min_m=0.0, x_max_m=self.params.actuator.cylinder.stroke_m, dt_s=dt_s)

    def reset(self, x0: Sequence[float], rng: np.random.Generator | None = None) -> None:
        (x0_m,) = (float(v) for v in x0)
        self.s = np.array([x0_m, 0.0, 0.0, 0.0])
        self.t = 0.0

    def advance(self, n_substeps: int, f_ref_n: np.ndarray) -> None:
        """Hold the force reference (``[F_ref]``, N) for n substeps."""
        f_ref = float(np.ravel(f_ref_n)[0])
        for _ in range(max(1, n_substeps)):
            x, v, f, fd = self.s
            fr = -friction_force(v, self.c) if self.friction else 0.0
            acc = (f + fr + self.f_ext) / self.params.moving_mass_kg
            fdd = self.a[3, 2] * f + self.a[3, 3] * fd + self.b[3, 0] * f_ref
            fd += self.dt * fdd
            f += self.dt * fd
            v += self.dt * acc
            x += self.dt * v
            self.s = np.array([x, v, f, fd])
            self.t += self.dt

    def _p_a(self) -> float:
        c = self.c
        return (self.s[2] + self.p_b * c.area_b + c.p_atm * (c.area_a - c.area_b)) / c.area_a

    def measure(self) -> list[Measurement]:
        return [Measurement(t=self.t, x_m=float(self.s[0]), p_a_pa=self._p_a(), p_b_pa=self.p_b)]

    def control_state(self) -> ControlState:
        return ControlState(self.s[:1].copy(), self.s[1:2].copy(), self._unit, self._unit * 0.0)

    def trace_row(self) -> tuple[float, ...]:
        x, v, f, _ = self.s
        nan = float("nan")
        return (x, v, self._p_a(), self.p_b, nan, f, nan, nan, x)

    def site_positions(self) -> np.ndarray:
        return np.zeros((0, 3))

    def check_link(self, link: str) -> None:
        raise ValueError(f"push/impact link {link!r}: the model plant has no links")
