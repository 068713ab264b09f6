"""One source of truth for every physical parameter in pneuarm.

Each field carries its unit, an allowed range and its source: a thesis section/equation, a
datasheet, or ``assumed: <reasoning>`` where the thesis gives no value. ``pneuarm params``
prints the table (``docs/parameters.md`` is generated from it), so the list of assumed values
lives here and nowhere else.

Parameter sets are frozen dataclasses validated on construction; a bad value raises a
``ValueError`` naming the field, the value and the allowed range. Overrides come from a
mapping or a TOML file, and unknown keys are rejected.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Self


def param(default: Any, unit: str, source: str, lo: float | None = None,
          hi: float | None = None, *, lo_open: bool = False, choices: tuple = (),
          required: bool = False) -> Any:
    """A dataclass field with unit, source and allowed range in its metadata.

    The default's type is the field's: a number (``lo``/``hi`` bound it; a NaN default means
    "not given" and NaN stays allowed), a string (any string, or one of ``choices``), a tuple
    of numbers (a vector of that length, every element finite and in [lo, hi]) or a dict (a
    table whose keys the set's owner checks; its default is copied per instance). A
    ``required`` field must be given in a table read with :meth:`ParamSet.from_table`; its
    default is only a placeholder of the right type.
    """
    metadata = dict(unit=unit, source=source, lo=lo, hi=hi, lo_open=lo_open, choices=choices,
                    required=required)
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=metadata)
    return field(default=default, metadata=metadata)


def _default(f: dataclasses.Field) -> Any:
    """A field's default value (its factory's product for a table)."""
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


class ParamSet:
    """Mixin: validation, overrides from mappings/TOML, and a printable table."""

    _name: ClassVar[str] = "params"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            md = f.metadata
            if "unit" not in md:
                continue
            value = getattr(self, f.name)
            where = f"{self._name}.{f.name}"
            default = _default(f)
            if md["choices"]:
                if value not in md["choices"]:
                    raise ValueError(f"{where} = {value!r}: must be one of {list(md['choices'])}")
                continue
            if isinstance(default, str):
                if not isinstance(value, str):
                    raise ValueError(f"{where} = {value!r}: must be a string")
                continue
            if isinstance(default, dict):
                if not isinstance(value, dict):
                    raise ValueError(f"{where} = {value!r}: must be a table")
                continue
            if isinstance(default, tuple):
                object.__setattr__(self, f.name, _vector(value, len(default), where, md))
                continue
            _check_number(value, default, where, md)
        self._check()

    def _check(self) -> None:
        """Cross-field checks; subclasses override."""

    def replace(self, **changes: Any) -> Self:
        """A copy with ``changes`` applied (validated; unknown names rejected)."""
        return self.with_overrides(changes)

    def with_overrides(self, overrides: dict[str, Any], prefix: str = "") -> Self:
        """A copy with overrides from a (possibly nested) mapping; unknown keys raise."""
        names = {f.name: f for f in dataclasses.fields(self)}
        changes: dict[str, Any] = {}
        for key, value in overrides.items():
            where = f"{prefix or self._name}.{key}"
            if key not in names:
                known = [f"{prefix or self._name}.{n}" for n in names]
                raise ValueError(f"unknown parameter {where!r}{nearest(where, known)}")
            current = getattr(self, key)
            if isinstance(current, ParamSet):
                if not isinstance(value, dict):
                    raise ValueError(f"{where} must be a table of parameters, got {value!r}")
                changes[key] = current.with_overrides(value, where)
            else:
                unit = names[key].metadata.get("unit", "")
                changes[key] = check_type(value, current, where, unit)
        try:
            return dataclasses.replace(self, **changes)
        except ValueError as exc:  # name the field by the path the user wrote
            msg = str(exc)
            if prefix and msg.startswith(self._name + "."):
                msg = prefix + msg[len(self._name):]
            raise ValueError(msg) from None

    @classmethod
    def from_table(cls, table: Any, where: str) -> Self:
        """A set from one table (e.g. a scenario's ``[[pushes]]`` entry): unknown keys are
        rejected by name, every ``required`` field must be given, types are strict and ranges
        checked; every error names ``where.<field>`` and the value."""
        if not isinstance(table, Mapping):
            raise ValueError(f"{where} = {table!r}: must be a table")
        fields = {f.name: f for f in dataclasses.fields(cls) if "unit" in f.metadata}
        for key in table:
            if key not in fields:
                raise ValueError(f"{where}.{key}: unknown field{nearest(str(key), fields)}; "
                                 f"known: {', '.join(fields)}")
        for name, f in fields.items():
            if f.metadata.get("required") and name not in table:
                raise ValueError(f"{where}.{name}: missing ({f.metadata['source']})")
        return cls().with_overrides(dict(table), prefix=where)

    @classmethod
    def from_toml(cls, path: str | Path) -> Self:
        """Defaults overridden by the tables of a TOML file."""
        return cls().with_overrides(read_toml(path, "parameter file"))

    def rows(self, prefix: str = "", owner: str = "") -> list[tuple[str, Any, str, str]]:
        """(name, value, unit, source) for every field, nested sets flattened.

        A value that differs from its field's own default was set by the enclosing set
        (``owner``, e.g. the arm's cylinders): its source says so.
        """
        out = []
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            name = f"{prefix}{f.name}"
            if isinstance(value, ParamSet):
                out += value.rows(name + ".", owner=f"{prefix}{f.name}")
            elif "unit" in f.metadata:
                source = f.metadata["source"]
                if owner and value != _default(f):
                    source = (f"set for {owner} (see its docstring in the enclosing parameter "
                              f"set); field default {f.default!r}: {source}")
                out.append((name, value, f.metadata["unit"], source))
        return out


def _check_number(value: Any, default: Any, where: str, md: Mapping[str, Any]) -> None:
    """A number field's value: its type, finite (or NaN where the default is NaN: not given)
    and inside [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where} = {value!r}: must be a number ({md['unit']})")
    if isinstance(default, int) and not isinstance(default, bool) and not isinstance(value, int):
        raise ValueError(f"{where} = {value!r}: must be an integer ({md['unit']})")
    if math.isnan(value) and isinstance(default, float) and math.isnan(default):
        return
    if not math.isfinite(value):
        raise ValueError(f"{where} = {value!r}: must be finite")
    lo, hi = md["lo"], md["hi"]
    if lo is not None and (value < lo or (md["lo_open"] and value == lo)):
        op = ">" if md["lo_open"] else ">="
        raise ValueError(f"{where} = {value!r}: must be {op} {lo} {md['unit']}")
    if hi is not None and value > hi:
        raise ValueError(f"{where} = {value!r}: must be <= {hi} {md['unit']}")


def _vector(value: Any, n: int, where: str, md: Mapping[str, Any]) -> tuple[float, ...]:
    """A vector field's value as a tuple of ``n`` floats, each finite and inside [lo, hi]."""
    try:
        items = [] if isinstance(value, str | Mapping) else list(value)
    except TypeError:
        items = []
    if len(items) != n or any(isinstance(v, bool) or not isinstance(v, numbers.Real) for v in items):
        raise ValueError(f"{where} = {value!r}: must be a list of {n} numbers ({md['unit']})")
    out = tuple(float(v) for v in items)
    for i, v in enumerate(out):
        _check_number(v, 0.0, f"{where}[{i}]", md)
    return out


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; unreadable or invalid files raise ``ValueError`` naming it."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read {what} {str(path)!r}: {exc.strerror}") from exc
    except UnicodeDecodeError:
        raise ValueError(f"{what} {str(path)!r} is not a text (UTF-8 TOML) file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {str(path)!r} is not valid TOML: {exc}") from None


def nearest(key: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the option nearest to ``key`` (difflib), else ``""``.

    A key that is the tail of a valid one (``controller.k`` for ``joints.theta13.controller.k``)
    is matched first: it usually lacks a prefix rather than being misspelt.
    """
    options = sorted(set(options))
    close = [o for o in options if o.endswith("." + key)][:2]
    parent, _, last = key.rpartition(".")
    if not close:  # a misspelt field of a table that exists: compare the field names
        siblings = {o.rpartition(".")[2]: o for o in options if o.rpartition(".")[0] == parent}
        close = [o for n, o in siblings.items() if n.startswith(last)][:2]  # kp: kp_n_per_m
        close = close or [siblings[m] for m in difflib.get_close_matches(last, list(siblings), n=1, cutoff=0.6)]
    if not close:
        close = difflib.get_close_matches(key, options, n=1, cutoff=0.8)
    if not close:  # a field under the wrong table
        by_last = {o.rpartition(".")[2]: o for o in options}
        close = [by_last[m] for m in difflib.get_close_matches(last, list(by_last), n=1, cutoff=0.8)]
    return " (did you mean " + " or ".join(repr(c) for c in close) + "?)" if close else ""


def flat_keys(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables -> dotted keys (lists are values)."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(flat_keys(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_type(value: Any, current: Any, where: str, unit: str = "") -> Any:
    """``value`` as the type of ``current``, strictly: no truncation, no bool as a number.

    An integer stays an integer (``1.5`` is an error, ``2.0`` is 2), a boolean stays a
    boolean (``true`` for a number is an error), a number may not be a string.
    """
    unit = f" ({unit})" if unit and unit != "-" else ""
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"{where} = {value!r}: must be true or false")
    if isinstance(current, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)
        raise ValueError(f"{where} = {value!r}: must be an integer{unit}")
    if isinstance(current, float):
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise ValueError(f"{where} = {value!r}: must be a number{unit}")
    if isinstance(current, str):
        if isinstance(value, str):
            return value
        raise ValueError(f"{where} = {value!r}: must be a string")
    if isinstance(current, dict):
        if isinstance(value, Mapping):
            return dict(value)
        raise ValueError(f"{where} = {value!r}: must be a table")
    return value


# --------------------------------------------------------------------------------------------
# Gas and environment (§3.1)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GasParams(ParamSet):
    """Air as an ideal gas, and the atmosphere around the cylinder.

    No c_p: eq. 8's volume factor kR/c_p + 1 equals k for an ideal gas (c_p = kR/(k-1) =
    1004.5 J/(kg K) for k = 1.4, R = 287), which the chamber model uses (cylinder.compress).
    The thesis's c_p = 1012 J/(kg K) would give 1.397 and a gas with c_p - c_v != R, whose
    closed chamber does not conserve P V/(k-1) + work; measured dry air at 20 °C has 1005.
    """

    _name: ClassVar[str] = "gas"
    k: float = param(1.4, "-", "§3.1: ratio of specific heats of air", 1.0, 2.0, lo_open=True)
    r_j_per_kg_k: float = param(287.0, "J/(kg K)", "§3.1: gas constant of air", 0.0, lo_open=True)
    critical_ratio: float = param(0.528, "-", "§3.1: critical pressure ratio (P_d/P_u)_cr for air", 0.0, 1.0, lo_open=True)
    t_supply_k: float = param(293.15, "K", "assumed: room-temperature supply air (20 °C); the thesis gives no temperature", 200.0, 400.0)
    p_atm_pa: float = param(101325.0, "Pa", "standard atmosphere (absolute)", 50e3, 120e3)
    thermo: str = param("adiabatic", "-", "§3.1, eq. 8 (adiabatic, T from eq. 6); 'isothermal' holds T = t_supply_k (the assumption behind eqs. 28-30)", choices=("adiabatic", "isothermal"))
    heat_time_constant_s: float = param(0.0, "s", "realism (0 = adiabatic walls, the thesis's eq. 8): chamber air relaxes to the wall temperature t_supply_k with this time constant, dT/dt = (T_w - T)/tau at fixed mass and volume; hardware preset: m c_v / (h A_wall) for a mid-stroke chamber of the testbed cylinder (8.4e-5 kg, c_v 718 J/(kg K), A_wall 3.3e-3 m^2) with h = 20 W/(m^2 K), the order of the convection coefficients measured in small cylinders, = 0.9 s", 0.0)


# --------------------------------------------------------------------------------------------
# Valve (§3.2.1, §3.3, App. B.1): Festo MPYE-5-M5-010-B proportional 5/3 valve
# --------------------------------------------------------------------------------------------
AREA_MAX_THESIS_M2 = 1.05e-5  # App. B.1, eqs. 127-128
AREA_MAX_DATASHEET_M2 = 1.8e-6  # SPEC: 0.528-law fit to the MPYE-M5's 100 l/min nominal flow


@dataclass(frozen=True)
class ValveParams(ParamSet):
    """Proportional 5/3 servo valve: voltage -> spool -> signed equivalent orifice area."""

    _name: ClassVar[str] = "valve"
    u_offset_v: float = param(5.25, "V", "§3.3.1: valve centre (offset) voltage", 0.0, 10.0)
    u_min_v: float = param(0.0, "V", "§3.3.1 / MPYE datasheet: command range 0-10 V", 0.0, 10.0)
    u_max_v: float = param(10.0, "V", "§3.3.1 / MPYE datasheet: command range 0-10 V", 0.0, 10.0)
    spool_cutoff_hz: float = param(45.0, "Hz", "§3.3.2: spool as a first-order low-pass, 45 Hz best fit", 0.0, lo_open=True)
    critical_frequency_hz: float = param(125.0, "Hz", "App. B.1: valve critical (full-stroke -3 dB) frequency, rate limit of A_eq", 0.0, lo_open=True)
    area_max_m2: float = param(AREA_MAX_THESIS_M2, "m^2", "App. B.1, eqs. 127-128: max |A_eq| = c_d A (datasheet-derived alternative 1.8e-6, see docs)", 0.0, 1e-3, lo_open=True)
    leak_area_m2: float = param(2.0e-8, "m^2", "assumed: |A_eq| never reaches zero in the underlapped valve (§3.2.1, Fig. 5); 2e-8 m^2 gives ~1.5 l/min leakage per port at 6 bar, within the MPYE's 7 l/min", 0.0)
    underlap_half_width_v: float = param(0.75, "V", "§3.2.1: the underlapped region spans about +-0.75 V about the offset (eq. 10: C_HP - C_LP = 1.5 V)", 0.0, 5.0, lo_open=True)
    model: str = param("underlapped", "-", "§3.2.1: 'underlapped' = port pressures as continuous tanh functions of voltage (eq. 10, method 4); 'overlapped' = ideal switch", choices=("underlapped", "overlapped"))
    plant_area_max_m2: float = param(0.0, "m^2", "realism: the valve's real max |A_eq| where it differs from the controllers' design value area_max_m2 (0 = the same); hardware preset: the datasheet-derived 1.8e-6 m^2 (SPEC: 0.528-law fit to the MPYE-M5's 100 l/min nominal flow)", 0.0, 1e-3)
    dead_band_v: float = param(0.0, "V", "realism (0 = none): half-width of a band around u_offset_v in which the spool opens no port; outside it the opening is shifted by it. Not in the hardware preset: the MPYE is underlapped (§3.2.1, Fig. 5), it has no overlap to give a dead band", 0.0, 2.0)
    hysteresis_v: float = param(0.0, "V", "realism (0 = none): width of a backlash on the spool command; hardware preset 0.04 V, assumed: the MPYE datasheet's hysteresis of <= 0.4 % of the maximum stroke as recalled (0.4 % of 10 V), unverified: no MPYE datasheet could be found to check it (searched for 'Festo MPYE hysteresis' and the MPYE-5-M5-010-B datasheet in the project's reference library, documentation, web pages and issue threads)", 0.0, 2.0)
    spool_rate_v_per_s: float = param(0.0, "V/s", "realism (0 = none): slew-rate limit of the spool; hardware preset: a sine of the full half-range 4.75 V passed at the App. B.1 critical frequency 125 Hz, 2 pi 125 Hz 4.75 V = 3730 V/s", 0.0)

    def _check(self) -> None:
        if not self.u_min_v < self.u_offset_v < self.u_max_v:
            raise ValueError(f"valve.u_offset_v = {self.u_offset_v}: must lie strictly inside "
                             f"(u_min_v, u_max_v) = ({self.u_min_v}, {self.u_max_v}) V")


# --------------------------------------------------------------------------------------------
# Friction (§3.2.2, eq. 12)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrictionParams(ParamSet):
    """Stribeck-tanh friction of the cylinder seals (eq. 12); defaults: the current fit."""

    _name: ClassVar[str] = "friction"
    f_static_n: float = param(5.3, "N", "§3.2.2 / §3.3.2: current fit F_S (older fit: 20.0)", 0.0)
    f_coulomb_n: float = param(5.3, "N", "§3.2.2 / §3.3.2: current fit F_C (older fit: 13.3)", 0.0)
    c_viscous_kg_per_s: float = param(5.3, "kg/s", "§3.2.2 / §3.3.2: current fit C_v (older fit: 4.4)", 0.0)
    exponent: float = param(5.0, "-", "§3.2.2: Stribeck exponent i", 0.0, lo_open=True)
    v_stribeck_m_per_s: float = param(0.1, "m/s", "§3.2.2: sliding speed coefficient v_S", 0.0, lo_open=True)
    k_tanh_s_per_m: float = param(1580.0, "s/m", "§3.2.2: tanh slope k_tanh (40 s/in)", 0.0, lo_open=True)
    pressure_gain: float = param(0.0, "-", "realism (0 = none): seal friction (all of eq. 12) scaled by 1 + g (p_mean - p_mid)/p_mid, p_mean the mean chamber pressure, p_mid = (P_S + P_E)/2 where the centred valve holds the chambers; not in the hardware preset: no measured value for the Bimba PFC seals (the thesis's fits, §3.2.2, give no pressure dependence)", -1.0, 1.0)
    stroke_gain: float = param(0.0, "-", "realism (0 = none): seal friction scaled by 1 + g (2 x/L - 1) along the stroke (rod-bearing side load growing towards one end); not in the hardware preset: no source gives a value", -1.0, 1.0)

    @classmethod
    def older_fit(cls) -> FrictionParams:
        """The original fit of [25] (§3.2.2): F_S = 20 N, F_C = 13.3 N, C_v = 4.4 kg/s."""
        return cls(f_static_n=20.0, f_coulomb_n=13.3, c_viscous_kg_per_s=4.4)


# --------------------------------------------------------------------------------------------
# Cylinder (§3.1, eq. 9) -- the thesis gives no bore, stroke or dead volumes
# --------------------------------------------------------------------------------------------
INCH = 0.0254
END_STOP_IMPEDANCE = 0.9999
END_STOP_DAMPRATIO = 2.0
"""assumed: the end caps are metal, rigid as far as the time step resolves them, and impacts on
them inelastic (no cushion model). Every end stop is a MuJoCo limit at its stiffest stable
setting: solref time constant 2 timesteps, impedance 0.9999 (MuJoCo's maximum) at any depth,
damping ratio 2: critically damped (1) the position correction of a step's penetration throws
the mass back at up to 1/4 of its impact speed, which depends on where in the step it hit and
spoils convergence; at 2 the rebound is below 4 % (tests/test_end_stops.py). A stop halts the
mass behind it within about one substep of travel at the impact speed (v dt); a held load F
sinks in by (1-d)/d (2 dt)^2 ratio^2 F / m_eff (d = impedance), < 10 nm."""


def end_stop_solref(timestep_s: float) -> list[float]:
    """MuJoCo ``solreflimit`` of an end stop (see ``END_STOP_DAMPRATIO``)."""
    return [2.0 * timestep_s, END_STOP_DAMPRATIO]


def end_stop_solimp() -> list[float]:
    """MuJoCo ``solimplimit`` of an end stop: the impedance flat at ``END_STOP_IMPEDANCE``."""
    return [END_STOP_IMPEDANCE, END_STOP_IMPEDANCE, 1e-4, 0.5, 2.0]


@dataclass(frozen=True)
class CylinderParams(ParamSet):
    """Double-acting single-rod cylinder with its supply; chamber a = cap side, b = rod side."""

    _name: ClassVar[str] = "cylinder"
    bore_m: float = param(1.0625 * INCH, "m", "assumed: Bimba PFC low-friction 1-1/16\" bore (§3.3; SPEC): reaches ~240 N at 6.5 bar, the 150-200 N of §4.3.3", 0.0, 0.5, lo_open=True)
    rod_m: float = param(0.3125 * INCH, "m", "assumed: 5/16\" rod, Bimba's rod for the 1-1/16\" bore", 0.0, 0.5, lo_open=True)
    stroke_m: float = param(2.0 * INCH, "m", "assumed: 2\" stroke (SPEC); B.2 uses positions 0...0.044 m inside it", 0.0, 2.0, lo_open=True)
    dead_volume_cap_m3: float = param(4.0e-6, "m^3", "assumed: the dead space of the chamber with its end-cap port (eq. 6: x_abs includes 'the dead space inherent to each chamber', §3.1.1), 4e-6 m^3 = 7 mm of the testbed's 1-1/16\" bore; the valve-to-cylinder tubing is not in it (the realism option tube_length_m adds it)", 0.0, lo_open=True)
    dead_volume_rod_m3: float = param(4.0e-6, "m^3", "assumed: as the cap side", 0.0, lo_open=True)
    tube_length_m: float = param(0.0, "m", "realism (0 = the valve at the ports, the thesis's model): length of each of the two tubes from the valve to the cylinder's ports; its volume adds to each chamber's dead volume and the valve's effect reaches the chamber tube_length_m / sqrt(k R T_supply) later (a pure transport delay at the speed of sound, rounded to physics substeps, at most 32 of them: 2 m at 5 kHz); hardware preset: assumed 0.3 m, a valve mounted beside the cylinder (the thesis gives no length): 0.3 m / 343 m/s = 0.87 ms, 4 substeps at 5 kHz", 0.0, 2.0)
    tube_bore_m: float = param(2.5e-3, "m", "assumed: inner diameter of the tubing (used only with tube_length_m > 0): 4 mm OD nylon tube, 2.5 mm ID (a push-in fitting on the MPYE-M5's M5 ports takes 4 mm tube; CKD's tube table: 4 mm nylon = 2.5 mm ID), 0.3 m of it is 1.5e-6 m^3", 0.0, 0.02, lo_open=True)
    p_supply_pa: float = param(6.5e5, "Pa", "assumed: 6.5 bar absolute (~80 psig) regulated supply (SPEC: 6-7 bar)", 0.0, 2e6, lo_open=True)
    p_exhaust_pa: float = param(101325.0, "Pa", "exhaust to atmosphere (absolute)", 0.0, 2e6, lo_open=True)
    supply_droop_pa_s_per_kg: float = param(0.0, "Pa s/kg", "realism (0 = a stiff supply): the valve's supply pressure drops by this times the mass flow drawn from it (the previous substep's inflows), the flow characteristic of the regulator 'just before the input to the valve' (§3.3); hardware preset: assumed 0.3 bar at 100 l/min ANR (2.0e-3 kg/s), the order of a miniature regulator's droop, = 1.5e7", 0.0)

    def _check(self) -> None:
        if self.rod_m >= self.bore_m:
            raise ValueError(f"cylinder.rod_m = {self.rod_m}: must be smaller than bore_m = {self.bore_m} m")
        if self.p_supply_pa <= self.p_exhaust_pa:
            raise ValueError(f"cylinder.p_supply_pa = {self.p_supply_pa}: must exceed "
                             f"p_exhaust_pa = {self.p_exhaust_pa} Pa")

    @property
    def tube_volume_m3(self) -> float:
        """Volume of one valve-to-port tube, added to each chamber's dead volume."""
        return math.pi * self.tube_bore_m**2 / 4.0 * self.tube_length_m

    @property
    def area_cap_m2(self) -> float:
        """Piston area on the cap side, A_cap of eq. 9."""
        return math.pi * self.bore_m**2 / 4.0

    @property
    def area_rod_m2(self) -> float:
        """Annulus area on the rod side, A_rod of eq. 9."""
        return math.pi * (self.bore_m**2 - self.rod_m**2) / 4.0


@dataclass(frozen=True)
class ActuatorParams(ParamSet):
    """A complete pneumatic actuator: gas, valve, cylinder, friction."""

    _name: ClassVar[str] = "actuator"
    gas: GasParams = field(default_factory=GasParams)
    valve: ValveParams = field(default_factory=ValveParams)
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    friction: FrictionParams = field(default_factory=FrictionParams)

    def _check(self) -> None:
        if self.cylinder.p_exhaust_pa < 0.2 * self.gas.p_atm_pa:
            raise ValueError(f"cylinder.p_exhaust_pa = {self.cylinder.p_exhaust_pa}: implausibly "
                             f"below atmosphere ({self.gas.p_atm_pa} Pa)")


# --------------------------------------------------------------------------------------------
# 1-DoF testbed (§3.3, Fig. 12; App. A.4.3; App. B.2)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TimingParams(ParamSet):
    """When a controller's output reaches the valve (defaults: the ideal loop, no delay).

    A controller step at tick i measures at tick i; its output is applied from tick
    i + delay, delay = control_delay_periods * (controller period) + delay_ticks + jitter, and
    held until the next output arrives. The inner force loop (1 kHz) is not delayed.
    """

    _name: ClassVar[str] = "timing"
    control_delay_periods: int = param(0, "-", "realism (0 = the output is applied in the tick it was computed): delay of a controller's output in its own periods; hardware preset 1: a slow task's output crosses to the fast task through a deterministic rate transition, one slow period later (Simulink/xPC Target multi-rate convention, App. A.3)", 0, 10)
    delay_ticks: int = param(0, "-", "realism (0 = none): a further fixed delay of each controller output in fast ticks (1 ms), e.g. the task execution time when outputs are written at the end of the task (§6.4.4: mean TeT 1.5 ms with one MPC, 4.3 ms with two); not in the preset (which takes the rate-transition convention above)", 0, 100)
    jitter_ticks: int = param(0, "-", "realism (0 = none): extra delay of each controller output, uniform in 0..n fast ticks (1 ms), drawn from the seed; not in the preset: with a rate transition the task execution time (TeT, §6.4.4: mean 1.5 ms, max 3 ms for one MPC) does not reach the output", 0, 100)
    overrun_probability: float = param(0.0, "-", "realism (0 = none): probability that a controller step overruns and its output is lost (the previous one held), App. B.3's CPU overloads; not in the preset: on the target an overload stopped the run (B.3), so the runs the thesis reports had none", 0.0, 0.5)


PRESETS = ("ideal", "hardware")
"""Named plant configurations (``plant.preset``): 'ideal' is the thesis's own simulation."""

# the valve, gas and timing values both plants share (the same valve, air and rig on both)
_HARDWARE_SHARED = {"actuator.valve.plant_area_max_m2": AREA_MAX_DATASHEET_M2,
                    "actuator.valve.hysteresis_v": 0.04,
                    "actuator.valve.spool_rate_v_per_s": 3730.0,
                    "actuator.gas.heat_time_constant_s": 0.9,
                    "timing.control_delay_periods": 1}
_HARDWARE_SENSORS = {"position_quantum_m": 6.2e-6, "position_noise_m": 3e-6,
                     "pressure_noise_pa": 500.0, "pressure_offset_pa": 1700.0,
                     "pressure_cutoff_hz": 160.0,
                     "velocity": "differentiated", "velocity_average_ticks": 4}
HARDWARE_PRESET: dict[str, dict[str, dict[str, Any]]] = {
    # plant -> scope ("plant" | "sensors") -> dotted key -> value. Every value is sourced in its
    # field's metadata ("hardware preset: ..."), none is fitted to a thesis result.
    "testbed": {
        "plant": {**_HARDWARE_SHARED, "actuator.cylinder.supply_droop_pa_s_per_kg": 1.5e7,
                  "actuator.cylinder.tube_length_m": 0.3},
        "sensors": {**_HARDWARE_SENSORS, "pressure_quantum_pa": 210.0, "force_noise_n": 0.1},
    },
    "arm": {
        "plant": {**_HARDWARE_SHARED, "arm.cylinder1.supply_droop_pa_s_per_kg": 1.5e7,
                  "arm.cylinder2.supply_droop_pa_s_per_kg": 1.5e7,
                  "arm.cylinder1.tube_length_m": 0.3, "arm.cylinder2.tube_length_m": 0.3},
        "sensors": dict(_HARDWARE_SENSORS),
    },
    # a custom robot (pneuarm.plants.custom): every cylinder of its actuator table as the
    # testbed's, under the values its table gives; its pressures through the testbed's A/D;
    # no force_noise_n (a robot has no load cell)
    "custom": {
        "plant": {**_HARDWARE_SHARED, "actuator.cylinder.supply_droop_pa_s_per_kg": 1.5e7,
                  "actuator.cylinder.tube_length_m": 0.3},
        "sensors": {**_HARDWARE_SENSORS, "pressure_quantum_pa": 210.0},
    },
}


def apply_preset(plant: str, plant_table: dict[str, Any], sensors_table: dict[str, Any],
                 where: str = "plant.preset") -> tuple[dict[str, Any], dict[str, Any]]:
    """The plant and sensors tables with ``plant_table['preset']``'s values filled in.

    Values the tables set themselves win over the preset's. 'ideal' adds nothing. An unknown
    preset raises a ``ValueError`` naming ``where`` and the value.
    """
    name = plant_table.get("preset", "ideal")
    if name not in PRESETS:
        raise ValueError(f"{where} = {name!r}: must be one of {list(PRESETS)}{nearest(str(name), PRESETS)}")
    if name == "ideal":
        return plant_table, sensors_table
    preset = HARDWARE_PRESET[plant]
    out = []
    for scope, table in (("plant", plant_table), ("sensors", sensors_table)):
        merged: dict[str, Any] = {}
        for key, value in preset[scope].items():
            node = merged
            *path, last = key.split(".")
            for part in path:
                node = node.setdefault(part, {})
            node[last] = value
        out.append(_deep_merge(merged, table))
    return out[0], out[1]


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


@dataclass(frozen=True)
class TestbedParams(ParamSet):
    """The air-bearing cart testbed with its shaker and stinger (horizontal)."""

    __test__: ClassVar[bool] = False  # not a pytest class
    _name: ClassVar[str] = "testbed"
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    moving_mass_kg: float = param(3.0, "kg", "App. B.2: 1-DoF moving mass (cart, rod and piston)", 0.0, lo_open=True)
    shaker_mass_kg: float = param(0.3, "kg", "assumed: moving mass of a small electrodynamic shaker's armature", 0.0, lo_open=True)
    stinger_stiffness_n_per_m: float = param(1.0e6, "N/m", "assumed: a few inches of 10-32 threaded rod (§3.3) in tension/compression, stiff enough that 250 N deflect it by 0.25 mm", 0.0, lo_open=True)
    stinger_damping_ns_per_m: float = param(20.0, "N s/m", "assumed: light structural damping of the stinger", 0.0)
    shaker_kp_n_per_m: float = param(3.0e5, "N/m", "assumed: PD position loop of the shaker (§4.1.3 method 1): holds its displacement within 1 mm against the 250 N an integrating controller can push back with", 0.0)
    shaker_kd_ns_per_m: float = param(2000.0, "N s/m", "assumed: shaker PD damping (about critical for shaker + cart)", 0.0)
    shaker_force_max_n: float = param(400.0, "N", "assumed: shaker force limit, above the cylinder's ~240 N", 0.0, lo_open=True)
    timestep_s: float = param(2e-4, "s", "§3.3.2: simulation at 5000 Hz", 1e-6, 1e-2)
    timing: TimingParams = field(default_factory=TimingParams)
    preset: str = param("ideal", "-", "named configuration: 'ideal' (the thesis's simulation) or 'hardware' (every realism option at its sourced value, HARDWARE_PRESET in pneuarm/params.py); values set beside it win", choices=PRESETS)


@dataclass(frozen=True)
class SensorParams(ParamSet):
    """Sensor noise and quantisation (defaults: ideal sensors)."""

    _name: ClassVar[str] = "sensors"
    position_noise_m: float = param(0.0, "m", "assumed: std of position noise (Bimba internal pot); hardware preset 3e-6 m, half the A/D step: the thesis calls the potentiometer signal 'generally very clean' (§4.2.6)", 0.0)
    pressure_noise_pa: float = param(0.0, "Pa", "assumed: std of pressure noise (SSI P51); hardware preset 500 Pa: 'notably noisier than position' (§4.2.6), ~0.07 % of a 100 psi span", 0.0)
    force_noise_n: float = param(0.0, "N", "assumed: std of interaction-force (load cell) noise; hardware preset 0.1 N, about 0.04 % of a 250 N cell", 0.0)
    position_quantum_m: float = param(0.0, "m", "position quantisation step (0 = none); hardware preset 6.2e-6 m: a 14-bit A/D over +-10 V (Quanser Q8, App. A.3) reading a potentiometer assumed excited at 10 V over the 2\" stroke, 20 V / 2^14 / 10 V x 50.8 mm; on the arm the stroke is quantised and mapped to the angle", 0.0)
    pressure_quantum_pa: float = param(0.0, "Pa", "pressure quantisation step (0 = none); hardware preset 210 Pa: the 14-bit +-10 V A/D (1.22 mV) on an assumed 4 V span over 100 psi (689 kPa)", 0.0)
    pressure_offset_pa: float = param(0.0, "Pa", "realism (0 = none): std of a constant offset of each pressure sensor, drawn once per run from the seed; hardware preset 1700 Pa, assumed 0.25 % of a 100 psi span", 0.0)
    pressure_cutoff_hz: float = param(0.0, "Hz", "realism (0 = ideal): first-order bandwidth of the pressure sensors (sampled at the 1 kHz loop rate); hardware preset 160 Hz, assumed 1 ms time constant of a P51-class transducer", 0.0)
    velocity: str = param("true", "-", "realism: the velocity the controller side gets. 'true' (the thesis's simulation, §5.4.2: 'free of the delay and noise problems'): the plant's ControlState carries the true velocity (read by the arm's feedforward = 'full' and the environment's observation) and the controllers estimate theirs from the measurement (Kalman filter or filtered differences, §4.2.6). 'differentiated' (§4.2.6: on hardware 'velocity was obtained by differentiating position'; §5.4.2): the backward difference of the measured (noisy, quantised) position at the 1 kHz sensor rate, averaged over velocity_average_ticks and low-passed at velocity_cutoff_hz, is both ControlState's velocity and the measurement's v_m_per_s, which the estimators and the MPCs use as their velocity (acceleration and jerk stay the Kalman filter's, as on the thesis's rig); hardware preset 'differentiated'", choices=("true", "differentiated"))
    velocity_average_ticks: int = param(1, "-", "realism (with velocity = 'differentiated'; 1 = a plain backward difference): the differentiated velocity averaged over this many 1 kHz backward differences, (x_k - x_{k-n}) / (t_k - t_{k-n}), mean delay n/2 ms; hardware preset 4: the thesis's four-step averaging filter (§4.2.6, named there with the Kalman filter for acceleration; assumed for the velocity, the thesis names no other filter)", 1, 50)
    velocity_cutoff_hz: float = param(0.0, "Hz", "realism (with velocity = 'differentiated'; 0 = none): a first-order low-pass on the averaged difference; not in the hardware preset: the thesis names no such filter for the velocity", 0.0, 500.0)
