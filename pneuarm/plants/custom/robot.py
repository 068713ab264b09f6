"""A user's robot: an MJCF plus a TOML actuator table, validated and composed into one model.

The table (``docs/your_robot.md``) declares one pneumatic cylinder per actuated joint::

    [plant]
    timestep_s = 2e-4                    # physics substep (5 kHz, §3.3.2)
    [defaults.actuator]                  # ActuatorParams fields shared by every cylinder
    cylinder.p_supply_pa = 6.5e5
    [cylinders.shoulder]                 # the axis name (Trace column prefix)
    joint = "shoulder"                   # the hinge or slide joint it drives
    sites = ["base_pivot", "arm_pin"]    # a pivoting cylinder: a tendon pin to pin
    length_retracted_m = 0.20            # pin-to-pin length at full retraction
    [cylinders.shoulder.actuator.cylinder]
    bore_m = 0.0254
    [links]
    arm = "arm_tip"                      # push sites: link name -> MJCF site

A scenario's ``plant.preset``, ``plant.actuator`` and ``plant.timing`` put the realism layer
on a loaded robot (:func:`on_rig`: a new ``Robot``, the table's cylinders with their realism).

A cylinder is either a *tendon* cylinder (``sites`` = two sites, or ``tendon`` = a spatial
tendon of the MJCF; its length is the stroke coordinate, stroke = length - length_retracted_m,
and the piston force acts along it) or a *slide* cylinder (no sites: ``joint`` is a slide joint,
a piston body; stroke = qpos - length_retracted_m). Bore, rod, stroke, dead volumes, valve,
supply and friction are an ``ActuatorParams`` (pneuarm.params) with its own validation.

pneuarm adds what it needs to the MJCF with ``MjSpec``: the tendons named by ``sites``, one
motor per cylinder (general actuator, gain 1, affine velocity bias: the kernel writes the
pressure force into its ctrl and the seal friction slope into its bias), a ``push_<link>`` site
per link, the ``implicitfast`` integrator and the timestep. It then checks the geometry and
puts the joint's end stops where the stroke ends (the cylinder's end caps; stiffness of
``params.END_STOP_IMPEDANCE``). Every mistake is a ``ValueError`` that names the table entry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pneuarm.params import (
    ActuatorParams,
    TimingParams,
    check_type,
    end_stop_solimp,
    end_stop_solref,
    flat_keys,
    nearest,
    read_toml,
)
from pneuarm.plants.scene import dress

TIMESTEP_S = 2e-4  # §3.3.2: physics at 5000 Hz (the loop needs 1/timestep to be a multiple of 1 kHz)
MIN_MOMENT_ARM_M = 2e-3
"""Default bound of the geometry check on |d(length)/dq| over the stroke (m/rad): assumed: below
2 mm the joint torque of a ~300 N cylinder is under 0.6 N m and the force the controllers ask
for (eq. 106) diverges near the toggle; the CRR arm's smallest is 7 mm (§6.4.2: 5 mm)."""
GEOMETRY_SAMPLES = 721  # samples of a joint's range in the geometry check (0.25° on a full turn)
MOTOR_PREFIX = "cylinder_"
CYLINDER_DRAWN_RADIUS_M = 0.008  # how the viewer draws a tendon cylinder (no physics)
CYLINDER_RGBA = [0.9, 0.55, 0.16, 1.0]
CYLINDER_FIELDS = {
    "joint": "the hinge or slide joint the cylinder drives (the axis)",
    "sites": "two MJCF sites, pin to pin: a tendon cylinder",
    "tendon": "a spatial tendon of the MJCF: a tendon cylinder",
    "length_retracted_m": "m: motor length (pin to pin, or slide qpos) at full retraction",
    "min_moment_arm_m": "m/rad: smallest |d(length)/dq| allowed over the stroke (hinge joints)",
    "actuator": "ActuatorParams overrides: gas, valve, cylinder, friction (pneuarm params)",
}
TOP_FIELDS = ("plant", "defaults", "cylinders", "links")
PLANT_FIELDS = {"timestep_s": "s: physics substep"}


@dataclass(frozen=True)
class Cylinder:
    """One validated cylinder of a table; ``q_retracted``/``q_extended``: the joint positions
    (rad or m) at which its stroke ends (set by the geometry check); ``friction_given``: the
    table sets its seal friction (a ``friction`` field here or in ``defaults.actuator``);
    ``actuator_keys``: the dotted ``ActuatorParams`` keys the table sets for it (in
    ``defaults.actuator`` or its own ``actuator``), which a preset does not change."""

    name: str
    joint: str
    kind: str  # "tendon" or "slide"
    tendon: str  # the tendon its motor acts on ("" for a slide cylinder)
    length0_m: float
    min_moment_arm_m: float
    actuator: ActuatorParams
    q_retracted: float = math.nan
    q_extended: float = math.nan
    friction_given: bool = True  # the table sets a friction field (else pneuarm's default fit)
    actuator_keys: frozenset[str] = frozenset()

    @property
    def motor(self) -> str:
        return MOTOR_PREFIX + self.name

    @property
    def range(self) -> tuple[float, float]:
        """The joint range the stroke allows (its end stops)."""
        return (min(self.q_retracted, self.q_extended), max(self.q_retracted, self.q_extended))


@dataclass(frozen=True)
class Robot:
    """A validated robot: the composed model (``MjSpec``) and its cylinders in axis order;
    ``timing``: when its controllers' outputs reach the valves (a scenario's ``plant.timing``,
    :func:`on_rig`; default the ideal loop)."""

    name: str
    model_path: str
    table_path: str
    spec: mujoco.MjSpec = field(repr=False, compare=False)
    cylinders: tuple[Cylinder, ...]
    links: Mapping[str, str]  # link name -> site
    units: tuple[str, ...]  # per axis "rad" (hinge) or "m" (slide)
    timing: TimingParams = field(default_factory=TimingParams)

    @property
    def axes(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cylinders)

    def compile(self) -> mujoco.MjModel:
        """A new compiled model (from the spec: MJCF text written by MuJoCo keeps 6 digits),
        with the arm's sky, floor and lights (``pneuarm.plants.scene.dress``; appearance only)."""
        return dress(self.spec.copy()).compile()

    @property
    def xml(self) -> str:
        """The composed MJCF, as MuJoCo writes it (rounded to 6 significant digits)."""
        return self.spec.to_xml()


def load_robot(model_path: str | Path, table_path: str | Path) -> Robot:
    """Read, compose and check a robot (``ValueError`` naming the file and the table entry)."""
    table_path = Path(table_path)
    doc = read_toml(table_path, "actuator table")
    try:
        return build_robot(model_path, doc, str(table_path))
    except ValueError as exc:
        raise ValueError(f"{table_path}: {exc}") from None


def _spec_from(model_path: str | Path) -> mujoco.MjSpec:
    path = Path(model_path)
    if not path.is_file():
        raise ValueError(f"model {str(path)!r}: no such file")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo's parser raises its own error types
        raise ValueError(f"model {str(path)!r}: MuJoCo cannot read it: {str(exc).strip().splitlines()[0]}") from None


def build_robot(model: str | Path | mujoco.MjSpec, doc: Mapping[str, Any], table: str = "table") -> Robot:
    """A :class:`Robot` from an MJCF (path or ``MjSpec``) and a parsed actuator table."""
    spec = model if isinstance(model, mujoco.MjSpec) else _spec_from(model)
    model_path = "" if isinstance(model, mujoco.MjSpec) else str(model)
    for key in doc:
        if key not in TOP_FIELDS:
            raise ValueError(f"{key}: unknown table{nearest(key, TOP_FIELDS)}; known: {', '.join(TOP_FIELDS)}")
    timestep_s = _timestep(_table(doc, "plant"))
    defaults = _table(doc, "defaults")
    for key in defaults:
        if key != "actuator":
            raise ValueError(f"defaults.{key}: unknown field (only defaults.actuator)")
    defaults_actuator = _table(defaults, "actuator", "defaults.")
    base = ActuatorParams().with_overrides(dict(defaults_actuator), prefix="defaults.actuator")
    cylinders_doc = _table(doc, "cylinders")
    if not cylinders_doc:
        raise ValueError("cylinders: missing (one [cylinders.<name>] table per actuated joint)")
    joints = {j.name: j for j in spec.joints if j.name}
    sites = {s.name for s in spec.sites if s.name}
    used_joints: dict[str, str] = {}
    cylinders = [_cylinder(spec, name, entry, base, defaults_actuator, used_joints)
                 for name, entry in cylinders_doc.items()]
    links = _table(doc, "links")
    for link, site in links.items():
        if not isinstance(site, str) or site not in sites:
            raise ValueError(f"links.{link} = {site!r}: unknown site{nearest(str(site), sites)}")
        if site != f"push_{link}":  # the recorder draws pushes at push_<link>
            s = spec.site(site)
            s.parent.add_site(name=f"push_{link}", pos=list(s.pos), quat=list(s.quat), group=4)
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    model = _compile(spec, model_path)
    checked = tuple(check_geometry(model, c) for c in cylinders)
    for c in checked:  # the end caps stop the joint where the stroke ends
        j = spec.joint(c.joint)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        hinge = j.type == mujoco.mjtJoint.mjJNT_HINGE
        j.range = [math.degrees(v) if hinge and spec.compiler.degree else v for v in c.range]
        j.solref_limit = end_stop_solref(timestep_s)
        j.solimp_limit = end_stop_solimp()
    _compile(spec, model_path)
    units = tuple("m" if joints[c.joint].type == mujoco.mjtJoint.mjJNT_SLIDE else "rad" for c in checked)
    return Robot(name=spec.modelname or Path(model_path).stem, model_path=model_path, table_path=table,
                 spec=spec, cylinders=checked, links=dict(links), units=units)


def _timestep(plant: Mapping[str, Any]) -> float:
    """The ``[plant]`` table's physics timestep (s), checked: it must divide the 1 ms tick."""
    for key in plant:
        if key not in PLANT_FIELDS:
            raise ValueError(f"plant.{key}: unknown field{nearest(key, PLANT_FIELDS)}; known: {', '.join(PLANT_FIELDS)}")
    timestep_s = check_type(plant.get("timestep_s", TIMESTEP_S), 0.0, "plant.timestep_s", "s")
    substeps = 1.0 / (1000.0 * timestep_s) if timestep_s > 0 else math.nan
    if not (timestep_s > 0 and abs(substeps - round(substeps)) < 1e-9 and round(substeps) >= 1):
        raise ValueError(f"plant.timestep_s = {plant.get('timestep_s')!r}: must divide the 1 ms loop "
                         "tick (e.g. 2e-4 s, 5 kHz)")
    return timestep_s


def _cylinder(spec: mujoco.MjSpec, name: str, entry: Any, base: ActuatorParams,
              defaults: Mapping[str, Any], used_joints: dict[str, str]) -> Cylinder:
    """One ``[cylinders.<name>]`` table, checked against the model: its joint, its transmission
    (the piston a slide joint, or a tendon pin to pin: added to ``spec``), its actuator
    parameters over ``base`` (``defaults``: the table it came from), and its motor (added to ``spec``). ``used_joints``: joint ->
    cylinder so far (one cylinder per joint)."""
    where = f"cylinders.{name}"
    if not name.isidentifier():
        raise ValueError(f"{where}: the name must be an identifier (letters, digits, _)")
    if not isinstance(entry, Mapping):
        raise ValueError(f"{where} = {entry!r}: must be a table")
    for key in entry:
        if key not in CYLINDER_FIELDS:
            raise ValueError(f"{where}.{key}: unknown field{nearest(key, CYLINDER_FIELDS)}; "
                             f"known: {', '.join(CYLINDER_FIELDS)}")
    joints = {j.name: j for j in spec.joints if j.name}
    joint = entry.get("joint")
    if joint is None:
        raise ValueError(f"{where}.joint: missing (the joint the cylinder drives)")
    if joint not in joints:
        raise ValueError(f"{where}.joint = {joint!r}: unknown joint{nearest(str(joint), joints)}; "
                         f"the model's joints: {', '.join(joints) or 'none'}")
    jtype = joints[joint].type
    if jtype not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
        raise ValueError(f"{where}.joint = {joint!r}: a cylinder drives a hinge or slide joint, "
                         "not a ball or free joint")
    if joint in used_joints:
        raise ValueError(f"{where}.joint = {joint!r}: already driven by cylinders.{used_joints[joint]} "
                         "(one cylinder per joint)")
    used_joints[joint] = name
    kind, tendon = _transmission(spec, name, entry, jtype)
    if kind == "tendon" and "length_retracted_m" not in entry:
        raise ValueError(f"{where}.length_retracted_m: missing (the pin-to-pin length at full retraction, m)")
    length0 = check_type(entry.get("length_retracted_m", 0.0), 0.0, f"{where}.length_retracted_m", "m")
    min_arm = check_type(entry.get("min_moment_arm_m", MIN_MOMENT_ARM_M), 0.0, f"{where}.min_moment_arm_m", "m/rad")
    for key, value in (("length_retracted_m", length0), ("min_moment_arm_m", min_arm)):
        if not math.isfinite(value) or (key == "length_retracted_m" and kind == "tendon" and value <= 0) \
                or value < 0:
            raise ValueError(f"{where}.{key} = {entry[key]!r}: must be a finite number "
                             + ("> 0 m" if key == "length_retracted_m" and kind == "tendon" else ">= 0"))
    overrides = entry.get("actuator", {})
    if not isinstance(overrides, Mapping):
        raise ValueError(f"{where}.actuator = {overrides!r}: must be a table of actuator parameters")
    actuator = base.with_overrides(dict(overrides), prefix=f"{where}.actuator")
    motor = spec.add_actuator(name=MOTOR_PREFIX + name)
    if kind == "tendon":
        motor.trntype = mujoco.mjtTrn.mjTRN_TENDON
        motor.target = tendon
    else:
        motor.trntype = mujoco.mjtTrn.mjTRN_JOINT
        motor.target = joint
    motor.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    motor.gainprm[0] = 1.0
    motor.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    friction_given = any(k == "friction" or k.startswith("friction.")
                         for table in (defaults, overrides) for k in table)
    return Cylinder(name=name, joint=joint, kind=kind, tendon=tendon, length0_m=length0,
                    min_moment_arm_m=min_arm, actuator=actuator, friction_given=friction_given,
                    actuator_keys=frozenset(flat_keys(defaults)) | frozenset(flat_keys(overrides)))


def nested(keys: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of ``pneuarm.params.flat_keys``: dotted keys -> nested tables."""
    out: dict[str, Any] = {}
    for key, value in keys.items():
        *path, last = key.split(".")
        node = out
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def on_rig(robot: Robot, timing: TimingParams, preset: Mapping[str, Any],
           actuator: Mapping[str, Any], where: str = "plant.actuator") -> Robot:
    """The robot as a scenario runs it: each cylinder's ``ActuatorParams`` with the preset's
    values (``preset``, dotted keys as ``pneuarm.params.HARDWARE_PRESET``'s ``actuator.``
    entries less that prefix) where its table sets none, then the scenario's own ``actuator``
    table (``where``: ``plant.actuator``) over every cylinder; and the output ``timing``.

    The precedence is the arm's (``pneuarm.params.apply_preset``: values written beside the
    preset win over it), with the actuator table one of those writings: ideal defaults <
    preset < the table (``defaults.actuator``, then ``cylinders.<name>.actuator``) <
    ``plant.actuator``. A value out of range raises a ``ValueError`` naming the key.
    """
    own = flat_keys(actuator)
    cylinders = []
    for c in robot.cylinders:
        under = {k: v for k, v in preset.items() if k not in c.actuator_keys}
        act = c.actuator.with_overrides(nested(under), prefix=f"plant.preset (cylinders.{c.name}.actuator)")
        act = act.with_overrides(dict(actuator), prefix=where)
        friction = c.friction_given or any(k.startswith("friction.") for k in own)
        cylinders.append(dataclasses.replace(c, actuator=act, friction_given=friction,
                                             actuator_keys=c.actuator_keys | frozenset(own)))
    return dataclasses.replace(robot, cylinders=tuple(cylinders), timing=timing)


def _transmission(spec: mujoco.MjSpec, name: str, entry: Mapping[str, Any], jtype) -> tuple[str, str]:
    """(kind, tendon) of cylinder ``name``: "slide" (a slide joint is the piston) or "tendon"
    (pin to pin: ``sites``, a tendon added to ``spec`` and drawn, or the model's ``tendon``)."""
    where = f"cylinders.{name}"
    sites = {s.name for s in spec.sites if s.name}
    tendons = {t.name: t for t in spec.tendons if t.name}
    if "sites" in entry and "tendon" in entry:
        raise ValueError(f"{where}: give sites or tendon, not both")
    if "sites" in entry:
        pair = entry["sites"]
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(s, str) for s in pair)):
            raise ValueError(f"{where}.sites = {pair!r}: must be two site names, pin to pin")
        for s in pair:
            if s not in sites:
                raise ValueError(f"{where}.sites: unknown site {s!r}{nearest(s, sites)}; "
                                 f"the model's sites: {', '.join(sorted(sites)) or 'none'}")
        if pair[0] == pair[1]:
            raise ValueError(f"{where}.sites = {pair!r}: two different sites")
        tendon = MOTOR_PREFIX + name
        if tendon in tendons:
            raise ValueError(f"{where}: the model already has a tendon named {tendon!r}")
        t = spec.add_tendon(name=tendon)
        t.wrap_site(pair[0])
        t.wrap_site(pair[1])
        t.width, t.rgba = CYLINDER_DRAWN_RADIUS_M, CYLINDER_RGBA  # seen in view and --video
        return "tendon", tendon
    if "tendon" in entry:
        tendon = entry["tendon"]
        if tendon not in tendons:
            raise ValueError(f"{where}.tendon = {tendon!r}: unknown tendon{nearest(str(tendon), tendons)}; "
                             f"the model's tendons: {', '.join(tendons) or 'none'}")
        return "tendon", tendon
    if jtype != mujoco.mjtJoint.mjJNT_SLIDE:
        raise ValueError(f"{where}: joint {entry.get('joint')!r} is a hinge: a cylinder on a hinge needs "
                         "sites (pin to pin) or a tendon; only a slide joint is a piston itself")
    return "slide", ""


def show_position(unit: str, q: float) -> str:
    """A joint position as messages show it: rad in degrees (``unit`` "rad"), else m."""
    return f"{math.degrees(q):.2f} deg" if unit == "rad" else f"{q:.4g} m"


def _table(doc: Mapping[str, Any], key: str, prefix: str = "") -> Mapping[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, Mapping):
        raise ValueError(f"{prefix}{key} = {value!r}: must be a table ([{prefix}{key}])")
    return value


def _compile(spec: mujoco.MjSpec, model_path: str) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as exc:
        raise ValueError(f"model {model_path!r}: MuJoCo cannot compile it with the cylinders: "
                         f"{str(exc).strip().splitlines()[0]}") from None


def moment_row(model: mujoco.MjModel, data: mujoco.MjData, actuator: int) -> np.ndarray:
    """Dense row ``actuator`` of MuJoCo's (sparse) actuator moment: d(length)/dq per dof."""
    row = np.zeros(model.nv)
    adr, nnz = data.moment_rowadr[actuator], data.moment_rownnz[actuator]
    row[data.moment_colind[adr:adr + nnz]] = data.actuator_moment[adr:adr + nnz]
    return row


def length_and_arm(model: mujoco.MjModel, data: mujoco.MjData, c: Cylinder,
                   q: float) -> tuple[float, np.ndarray]:
    """(motor length, moment row) with the cylinder's joint at ``q``, every other at qpos0."""
    j = model.joint(c.joint)
    data.qpos[:] = model.qpos0
    data.qpos[j.qposadr[0]] = q
    mujoco.mj_fwdPosition(model, data)
    return float(data.actuator_length[model.actuator(c.motor).id]), moment_row(model, data, model.actuator(c.motor).id)


def check_geometry(model: mujoco.MjModel, c: Cylinder) -> Cylinder:
    """Where the stroke ends in the joint's range, with the checks of ``docs/your_robot.md``.

    The joint's MJCF range is its mechanical range; the stroke [0, stroke_m] must map into it
    one to one: the length reaches both ends of the stroke inside the range, once each, and
    between them d(length)/dq keeps its sign with |d(length)/dq| >= ``min_moment_arm_m`` (no
    toggle inside the stroke). Returns ``c`` with the joint positions of the two ends.
    """
    where = f"cylinders.{c.name}"
    j = model.joint(c.joint)
    hinge = model.jnt_type[j.id] == mujoco.mjtJoint.mjJNT_HINGE

    def fmt(q: float) -> str:
        return show_position("rad" if hinge else "m", q)

    stroke = c.actuator.cylinder.stroke_m
    if not model.jnt_limited[j.id]:
        raise ValueError(f"{where}.joint = {c.joint!r}: the joint has no range; give it its mechanical "
                         "range (range=\"lo hi\" in the MJCF), inside which the stroke must lie")
    lo, hi = (float(v) for v in model.jnt_range[j.id])
    data = mujoco.MjData(model)
    dof = j.dofadr[0]
    if c.kind == "slide":
        q0, q1 = c.length0_m, c.length0_m + stroke
        if q0 < lo - 1e-12 or q1 > hi + 1e-12:
            raise ValueError(f"{where}: the stroke [{fmt(q0)}, {fmt(q1)}] (length_retracted_m + "
                             f"[0, {stroke:g}] m) lies outside the joint range [{fmt(lo)}, {fmt(hi)}] of {c.joint!r}")
        return _with_ends(c, q0, q1)
    qs = np.linspace(lo, hi, GEOMETRY_SAMPLES)
    lengths, rows = zip(*(length_and_arm(model, data, c, q) for q in qs))
    lengths, rows = np.array(lengths), np.array(rows)
    own = np.abs(rows[:, dof])
    other = np.abs(np.delete(rows, dof, axis=1)).max(axis=1) if model.nv > 1 else np.zeros(len(qs))
    if np.any(other > 1e-9 + 1e-6 * own.max()):
        dofs = [k for k in range(model.nv) if k != dof and np.abs(rows[:, k]).max() > 1e-9 + 1e-6 * own.max()]
        names = sorted({model.joint(model.dof_jntid[k]).name for k in dofs})
        raise ValueError(f"{where}: its length also changes with joint(s) {', '.join(names)}: a cylinder "
                         f"acts on one joint (put its two sites on the bodies {c.joint!r} connects)")
    s = lengths - c.length0_m
    ends = []
    for target, what in ((0.0, "full retraction"), (stroke, "full extension")):
        sign = np.sign(s - target)
        cross = np.flatnonzero(sign[:-1] * sign[1:] <= 0)
        if cross.size == 0:
            raise ValueError(f"{where}: cannot reach {what} (stroke {target:g} m, length "
                             f"{c.length0_m + target:.4g} m): over the joint range [{fmt(lo)}, {fmt(hi)}] "
                             f"of {c.joint!r} its length spans [{lengths.min():.4g}, {lengths.max():.4g}] m "
                             f"(stroke [{s.min():.4g}, {s.max():.4g}] m); check length_retracted_m, "
                             "the stroke and the sites")
        qa = [float(_bisect(model, data, c, qs[k], qs[k + 1], target)) for k in cross]
        qa = sorted(set(round(q, 12) for q in qa))
        if len(qa) > 1:
            raise ValueError(f"{where}: the length reaches {what} at {len(qa)} joint positions "
                             f"({', '.join(fmt(q) for q in qa)}): the joint range [{fmt(lo)}, {fmt(hi)}] "
                             "passes a toggle; narrow it to one side")
        ends.append(qa[0])
    a, b = sorted(ends)
    qq = np.linspace(a, b, 401)
    arms = np.array([length_and_arm(model, data, c, q)[1][dof] for q in qq])
    worst = int(np.argmin(np.abs(arms)))
    if np.any(np.sign(arms) != np.sign(arms[0])):
        raise ValueError(f"{where}: toggle inside the stroke: the moment arm d(length)/d({c.joint}) changes "
                         f"sign near {fmt(qq[worst])} (the stroke spans [{fmt(a)}, {fmt(b)}])")
    if abs(arms[worst]) < c.min_moment_arm_m:
        raise ValueError(f"{where}: the moment arm d(length)/d({c.joint}) falls to {1e3 * arms[worst]:.3g} mm/rad "
                         f"at {fmt(qq[worst])}, below min_moment_arm_m = {c.min_moment_arm_m:g} (near a toggle; "
                         f"the stroke spans [{fmt(a)}, {fmt(b)}])")
    return _with_ends(c, ends[0], ends[1])


def _with_ends(c: Cylinder, q_retracted: float, q_extended: float) -> Cylinder:
    from dataclasses import replace

    return replace(c, q_retracted=float(q_retracted), q_extended=float(q_extended))


def _bisect(model, data, c: Cylinder, a: float, b: float, target: float) -> float:
    """The joint position in [a, b] where the stroke is ``target`` (bisection to round-off)."""
    fa = length_and_arm(model, data, c, a)[0] - c.length0_m - target
    if fa == 0.0:
        return a
    for _ in range(80):
        m = 0.5 * (a + b)
        fm = length_and_arm(model, data, c, m)[0] - c.length0_m - target
        if fm == 0.0 or b - a < 1e-14:
            return m
        if (fm > 0) == (fa > 0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)
