"""Parameters of the CRR two-link arm (§6.2, App. D): one source of truth.

The MJCF (``pneuarm/plants/arm/crr_arm.xml``), the kinematic maps (:mod:`pneuarm.plants.arm.geometry`) and the
Pinocchio models (:mod:`pneuarm.plants.arm.dynamics`) are all built from :class:`ArmParams`.

Masses and inertias come from App. D.2 (eqs. 175-176) and the lumped link of App. D.4.1. The
thesis gives no lengths, angles or centres of mass; every such value is marked
``assumed: <why>`` in its source. The design targets are those of §6.4.2: θ13 over about
11°-72° across the stroke of cylinder 1 and moment arms of 5-50 mm (``pneuarm/plants/arm/README.md``
shows how the numbers were chosen).

Frames and signs (App. D.1). Every body frame has its z axis normal to the arm plane, and
angles are counter-clockwise about it. Frame 1 (the base) has its origin at the hinge A; the
arm plane is the world x-z plane, and the base x axis makes the constant angle ``theta01_rad``
with the world x axis (App. D.3: θ03 = θ01 + θ13). Link 3's x axis runs from A to B; link 5's
x axis runs from B to U (the thesis's θ35 of eq. 100 is the angle from x3 to BU). Cylinder
frames 2 and 4 have their x axis along the cylinder, from the pivot (P, S) to the rod end
(R, U).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from pneuarm.params import (
    INCH,
    PRESETS,
    ActuatorParams,
    CylinderParams,
    ParamSet,
    TimingParams,
    param,
)

DEG = math.pi / 180.0


def _cylinder1() -> CylinderParams:
    return CylinderParams(bore_m=1.0625 * INCH, rod_m=0.3125 * INCH, stroke_m=1.25 * INCH)


def _cylinder2() -> CylinderParams:
    return CylinderParams(bore_m=0.75 * INCH, rod_m=0.25 * INCH, stroke_m=2.0 * INCH)


PISTON_SPEED_MAX_M_PER_S = 2.5
"""assumed: the fastest a piston reaches a stop (measured 2.2 m/s: a 300 N force step on cylinder 2
from its retracted end, no valve in the way; tests/test_end_stops.py). A stop lets a piston pass
by at most one timestep of travel (``params.END_STOP_DAMPRATIO``), so the toggle must lie at
least ``PISTON_SPEED_MAX_M_PER_S * timestep_s`` beyond each end of the stroke."""


def check_triangles(p: ArmParams) -> None:
    """Raise ``ValueError`` unless both triangles close over the whole stroke without toggling.

    A triangle toggles where its three points become collinear (αA or αB = 0 or π): there the
    moment arm vanishes and θ(d) has two branches. The toggle must lie farther beyond each end
    of the stroke than the end stops can let the piston pass (``PISTON_SPEED_MAX_M_PER_S`` times
    one timestep), or an impact could carry the arm onto the mirror branch.
    """
    margin_m = PISTON_SPEED_MAX_M_PER_S * p.timestep_s
    joints = (("d1", "P-A-R", "l_PR", p.l_pa_m, p.l_ar_m, p.d1_retracted_m, p.cylinder1.stroke_m, p.l_qr_m),
              ("d2", "S-B-U", "l_SU", p.l_sb_m, p.l_bu_m, p.d2_retracted_m, p.cylinder2.stroke_m, p.l_tu_m))
    for d_name, triangle, side, a, b, d_retracted, stroke, rod in joints:
        lo, hi = abs(a - b), a + b
        for end, d in (("retracted", d_retracted), ("extended", d_retracted + stroke)):
            length = d + rod
            if not lo < length < hi:
                raise ValueError(f"arm: {d_name} ({end}) = {d:.6g} m gives {side} = {length:.6g} m; "
                                 f"triangle {triangle} closes only for {side} in ({lo:.6g}, {hi:.6g}) m")
            to_toggle = length - lo if end == "retracted" else hi - length
            if to_toggle < margin_m:
                raise ValueError(f"arm: {d_name} ({end}) = {d:.6g} m puts triangle {triangle}'s "
                                 f"toggle {to_toggle * 1e3:.4g} mm beyond the stroke; the end stops "
                                 f"need {margin_m * 1e3:.4g} mm ({PISTON_SPEED_MAX_M_PER_S} m/s x "
                                 f"timestep {p.timestep_s} s)")


@dataclass(frozen=True)
class ArmParams(ParamSet):
    """Geometry, mass properties and cylinders of the CRR planar arm (App. D)."""

    _name: ClassVar[str] = "arm"

    # --- cylinders (the pneumatic actuators of joints 1 and 2) -------------------------------
    cylinder1: CylinderParams = field(default_factory=_cylinder1)
    """Cylinder 1 (barrel 2a, piston 2b), drives θ13. assumed: Bimba 1-1/16" bore, 1-1/4" stroke:
    the stroke spans θ13 = 11°-72° (§6.4.2) and the bore holds the arm at the 7 mm moment arm."""
    cylinder2: CylinderParams = field(default_factory=_cylinder2)
    """Cylinder 2 (barrel 4a, piston 4b), drives θ35. assumed: Bimba 3/4" bore, 2" stroke."""

    # --- joint 1: triangle P-A-R (Fig. 79, eqs. 146-151) -------------------------------------
    l_pa_m: float = param(0.160, "m", "assumed: base pivot P to hinge A; with l_ar_m and the 1.25\" stroke gives θ13 = 11°-72° and a 50 mm peak moment arm (§6.4.2)", 0.0, 1.0, lo_open=True)
    l_ar_m: float = param(0.063, "m", "assumed: hinge A to rod end R on link 3; sets the ~50 mm peak moment arm (§6.4.2: 5-50 mm)", 0.0, 1.0, lo_open=True)
    gamma_a1_rad: float = param(0.0, "rad", "assumed: P lies on the -x1 axis of the base frame (App. D.1: angle of AP from -x1)", -math.pi, math.pi)
    gamma_a2_rad: float = param(-2.0 * DEG, "rad", "assumed: R lies 2° below the link-3 axis AB; γA1 + γA2 = -2° brings the minimum moment arm at 11° down to ~7 mm (§6.4.2: 5 mm)", -math.pi, math.pi)
    l_qr_m: float = param(0.1557, "m", "assumed: piston Q to rod end R (rod length), chosen so that full extension is θ13 = 11° (§6.4.2)", 0.0, 1.0, lo_open=True)
    d1_retracted_m: float = param(0.035, "m", "assumed: l_PQ at full retraction (rear clevis, end cap and cushion of a Bimba body)", 0.0, 1.0, lo_open=True)

    # --- joint 2: triangle S-B-U (Fig. 80, eqs. 152-157) -------------------------------------
    l_ab_m: float = param(0.200, "m", "assumed: link-3 length A to B; a uniform 0.678 kg link with (I3)_G3 = 2.0e-3 kg m^2 (eq. 176) is 0.19 m long", 0.0, 2.0, lo_open=True)
    l_sb_m: float = param(0.140, "m", "assumed: barrel pivot S on link 3 to hinge B (S is 60 mm from A)", 0.0, 1.0, lo_open=True)
    l_bu_m: float = param(0.040, "m", "assumed: hinge B to rod end U on link 5 (the lever of joint 2): moment arms 19-40 mm", 0.0, 1.0, lo_open=True)
    gamma_b_rad: float = param(0.0, "rad", "assumed: S lies on the link-3 axis AB (App. D.1: BS makes π + γB with x3)", -math.pi, math.pi)
    l_tu_m: float = param(0.0683, "m", "assumed: piston T to rod end U, chosen so that full retraction is αB = 20° (θ35 = -160°)", 0.0, 1.0, lo_open=True)
    d2_retracted_m: float = param(0.035, "m", "assumed: l_ST at full retraction (as cylinder 1)", 0.0, 1.0, lo_open=True)

    # --- link 5 and the end point C ------------------------------------------------------------
    l_bc_x_m: float = param(-0.2598, "m", "assumed: (l_BC)_x5; C is 0.30 m from B at -150° from BU so the lower link hangs near vertical mid-range", -2.0, 2.0)
    l_bc_y_m: float = param(-0.1500, "m", "assumed: (l_BC)_y5 (see l_bc_x_m)", -2.0, 2.0)
    l_bg5_x_m: float = param(-0.1299, "m", "assumed: (l_BG5)_x5, half-way to C; a uniform 0.2415 kg rod with (I5)_G5 = 2.7e-3 (eq. 176) is 0.37 m long", -2.0, 2.0)
    l_bg5_y_m: float = param(-0.0750, "m", "assumed: (l_BG5)_y5, half-way to C", -2.0, 2.0)

    # --- link 3 -----------------------------------------------------------------------------------
    l_ag3_x_m: float = param(0.078, "m", "assumed: (l_AG3)_x3; puts the COM of link 3 + cylinder 4 at 91 mm from A mid-range, as the lumped values of App. D.4.1 imply", -1.0, 1.0)
    l_ag3_y_m: float = param(0.0, "m", "assumed: (l_AG3)_y3, COM on the link axis", -1.0, 1.0)

    # --- cylinder bodies -------------------------------------------------------------------------
    l_pg2a_m: float = param(0.040, "m", "assumed: P to barrel-2a COM along the cylinder axis (middle of a 1.25\" Bimba body)", 0.0, 1.0)
    l_sg4a_m: float = param(0.050, "m", "assumed: S to barrel-4a COM along the cylinder axis (middle of a 2\" Bimba body)", 0.0, 1.0)

    # --- masses (App. D.2, eq. 175) and inertias Izz (eq. 176) ----------------------------------
    m1_kg: float = param(0.8570, "kg", "App. D.2, eq. 175: base (fixed)", 0.0, lo_open=True)
    m2a_kg: float = param(0.3250, "kg", "App. D.2, eq. 175: barrel of cylinder 1", 0.0, lo_open=True)
    m2b_kg: float = param(0.0822, "kg", "App. D.2, eq. 175: piston and rod of cylinder 1", 0.0, lo_open=True)
    m3_kg: float = param(0.6780, "kg", "App. D.2, eq. 175: middle link 3", 0.0, lo_open=True)
    m4a_kg: float = param(0.3250, "kg", "App. D.2, eq. 175: barrel of cylinder 2", 0.0, lo_open=True)
    m4b_kg: float = param(0.0987, "kg", "App. D.2, eq. 175: piston and rod of cylinder 2", 0.0, lo_open=True)
    m5_kg: float = param(0.2415, "kg", "App. D.2, eq. 175: lower link 5 with the end point C", 0.0, lo_open=True)
    i2a_p_kg_m2: float = param(2.6e-3, "kg m^2", "App. D.2, eq. 176: (I2a)_P, about the pivot P", 0.0, lo_open=True)
    i2b_q_kg_m2: float = param(2.7e-4, "kg m^2", "App. D.2, eq. 176: (I2b)_Q; the COM of 2b is taken at Q (eq. 188: v_G2b = v_Q)", 0.0, lo_open=True)
    i3_g3_kg_m2: float = param(2.0e-3, "kg m^2", "App. D.2, eq. 176: (I3)_G3", 0.0, lo_open=True)
    i4a_g4a_kg_m2: float = param(5.3e-3, "kg m^2", "App. D.2, eq. 176: (I4a)_G4a", 0.0, lo_open=True)
    i4b_t_kg_m2: float = param(3.3e-4, "kg m^2", "App. D.2, eq. 176: (I4b)_Q (read as about T, the piston of cylinder 2; COM at T, eq. 193)", 0.0, lo_open=True)
    i5_g5_kg_m2: float = param(2.7e-3, "kg m^2", "App. D.2, eq. 176: (I5)_G5", 0.0, lo_open=True)

    # --- lumped link 3 of the simplified model (App. D.4.1) ----------------------------------------
    m3_lumped_kg: float = param(1.09, "kg", "App. D.4.1: link 3 expanded to include the cylinder (m3 + m4a + m4b = 1.10 kg)", 0.0, lo_open=True)
    i3_lumped_g3_kg_m2: float = param(0.0038, "kg m^2", "App. D.4.1: I_G3 of the lumped link 3", 0.0, lo_open=True)
    i3_lumped_a_kg_m2: float = param(0.0129, "kg m^2", "App. D.4.1: (I3)_A of the lumped link 3 (its COM is then sqrt((I_A - I_G)/m) = 91.4 mm from A, taken on the link axis)", 0.0, lo_open=True)

    # --- placement -----------------------------------------------------------------------------------
    theta01_rad: float = param(138.0 * DEG, "rad", "assumed: base x axis at 138° to the world horizontal, so link 3 swings from 31° above to 30° below the horizontal (pointing to -x) over 11°-72°, and gravity drives θ13 towards its retracted stop (largest moment arm)", -math.pi, math.pi)
    base_height_m: float = param(0.60, "m", "assumed: hinge A above the floor of the scene (the foot clears the floor)", 0.0, 5.0)
    gravity_m_per_s2: float = param(9.81, "m/s^2", "standard gravity", 0.0)

    # --- simulation --------------------------------------------------------------------------------------
    timestep_s: float = param(2e-4, "s", "§3.3.2: physics at 5000 Hz", 1e-6, 1e-2)
    loop_timeconst_s: float = param(8e-4, "s", "SPEC facts: connect solref 0.0008 s closes a slider-crank to ~1e-6 m at 0.2 ms (must stay >= 2 timesteps)", 0.0, lo_open=True)
    piston_force_limit_n: float = param(2000.0, "N", "assumed: ctrlrange of the piston force motors, far above the ~320 N of a 1-1/16\" bore at 6.5 bar", 0.0, lo_open=True)

    def _check(self) -> None:
        if self.loop_timeconst_s < 2.0 * self.timestep_s:
            raise ValueError(f"arm.loop_timeconst_s = {self.loop_timeconst_s}: must be at least "
                             f"2 * timestep_s = {2.0 * self.timestep_s} s (MuJoCo soft constraints)")
        if self.i2a_p_kg_m2 <= self.m2a_kg * self.l_pg2a_m**2:
            raise ValueError(f"arm.l_pg2a_m = {self.l_pg2a_m}: (I2a)_P = {self.i2a_p_kg_m2} "
                             f"kg m^2 must exceed m2a * l_pg2a^2 (positive inertia about G2a)")
        if self.i3_lumped_a_kg_m2 <= self.i3_lumped_g3_kg_m2:
            raise ValueError(f"arm.i3_lumped_a_kg_m2 = {self.i3_lumped_a_kg_m2}: must exceed "
                             f"i3_lumped_g3_kg_m2 = {self.i3_lumped_g3_kg_m2} (parallel axes)")
        # The triangles must close and keep their orientation over the whole stroke (no toggle
        # through the collinear configuration): checked here so a bad set fails on construction.
        check_triangles(self)

    @property
    def l_ag3_lumped_m(self) -> float:
        """Distance A-G3 of the lumped link 3, from the parallel-axis theorem (App. D.4.1)."""
        return math.sqrt((self.i3_lumped_a_kg_m2 - self.i3_lumped_g3_kg_m2) / self.m3_lumped_kg)


def default_arm_params() -> ArmParams:
    """The default CRR arm (App. D values plus the documented assumptions)."""
    return ArmParams()


DESIGN_DYNAMICS = ("full", "simplified")
DESIGN_MOMENT_ARMS = ("exact", "simplified")
DESIGN_STIFFNESS = ("tangent", "secant")


@dataclass(frozen=True)
class ArmDesignParams(ParamSet):
    """The joint controllers' design model of the arm (§6.3): what the plant tells them
    (``ArmPlant.info``: eq. 105's inertia and gravity stiffness) and what their control state
    holds (the moment arms that turn a torque into a piston force and the pressures' force
    into a torque, eq. 106; the gravity torques a feedforward adds). The plant itself always
    runs the full model with the exact linkage."""

    _name: ClassVar[str] = "design"
    dynamics: str = param("full", "-", "eq. 105's I and K(g, x) (and the gravity feedforward's g(θ)) from 'full': the closed-chain model of App. D.3, or 'simplified': the double pendulum of App. D.4.1 with the lumped link 3 (arm.m3_lumped_kg, arm.i3_lumped_g3_kg_m2, arm.i3_lumped_a_kg_m2), the thesis's design model (§6.2.3, §6.3)", choices=DESIGN_DYNAMICS)
    moment_arms: str = param("exact", "-", "the controllers' torque <-> piston force maps: 'exact' (∂s/∂θ of the linkage) or 'simplified' (eqs. 101-102, -l_AR sin θ13 and -l_BU sin θ35: §6.3, 'the conversions specified in equations (101) and (102) are used to produce force references')", choices=DESIGN_MOMENT_ARMS)
    stiffness: str = param("tangent", "-", "how eq. 105's K(g, x) is read: 'tangent' = -∂g/∂θ at the design point (the linearisation, §6.3: 'using the linearization ... as a guide'), or 'secant' = -g(θ0)/θ0 (gravity as a spring through θ = 0 that holds the design point: another reading of 'a stiffness term due to gravity')", choices=DESIGN_STIFFNESS)


CONFIGURATIONS = ("pneuarm", "thesis")
THESIS_CONFIGURATION: dict[str, Any] = {
    # plant.configuration = "thesis": the joint controllers as §6.3 configured them. Values
    # written beside it win. (The joints' feedforward default becomes "none" with it:
    # pneuarm.plants.arm.scenario; eq. 105 carries gravity as its stiffness term and
    # Chapter 6 mentions no gravity feedforward.)
    "design.dynamics": "simplified",  # §6.2.3, §6.3: the double pendulum of App. D.4.1
    "design.moment_arms": "simplified",  # §6.3: eqs. 101-102 produce the force references
}
THESIS_FEEDFORWARD = "none"
"""The joints' feedforward under ``plant.configuration = "thesis"``: none (§6.3.1's eq. 105
holds gravity as K(g, x); no feedforward is mentioned in Chapter 6)."""


@dataclass(frozen=True)
class ArmPlantParams(ParamSet):
    """Every physical parameter of the arm plant: the arm itself (geometry, masses, the two
    cylinders) and the gas, valve and seal friction its two actuators share.

    ``actuator.cylinder`` is not used: each actuator takes its cylinder from
    ``arm.cylinder1`` / ``arm.cylinder2`` (:func:`pneuarm.plants.arm.plant.arm_actuators`).
    """

    _name: ClassVar[str] = "plant"
    arm: ArmParams = field(default_factory=ArmParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    timing: TimingParams = field(default_factory=TimingParams)
    design: ArmDesignParams = field(default_factory=ArmDesignParams)
    preset: str = param("ideal", "-", "named configuration: 'ideal' (the thesis's simulation) or 'hardware' (HARDWARE_PRESET in pneuarm/params.py); values set beside it win", choices=PRESETS)
    configuration: str = param("pneuarm", "-", "how the joint controllers are configured: 'pneuarm' (the full model's inertia for eq. 105, exact moment arms, gravity fed forward: docs/arm_control.md) or 'thesis' (§6.3 as the thesis configured it: THESIS_CONFIGURATION in pneuarm/plants/arm/params.py, the App. D.4.1 design model, eqs. 101-102, no feedforward); values set beside it win (docs/fidelity.md)", choices=CONFIGURATIONS)
