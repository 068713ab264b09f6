"""``plant.preset = "hardware"`` on a custom robot (issue 27): the preset's realism on every
cylinder of the actuator table and on the sensors, the precedence (preset < the table <
``plant.actuator`` and the keys beside it), the keys a robot refuses, the sensors' numbers,
the valve's reduced area in a step response, and the run in the compiled ticks, reproducible
and equal to the Python ticks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pneuarm.params import AREA_MAX_THESIS_M2, HARDWARE_PRESET, flat_keys
from pneuarm.pneumatics.cylinder import STATE_MDOT_A, STATE_P_A, STATE_P_B
from pneuarm.scenarios.run import build_run
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.loop import run_loop

ROOT = Path(__file__).resolve().parents[1]
HW = ["plant.preset=hardware"]
PRESET = HARDWARE_PRESET["custom"]


def _values(scn) -> dict[str, object]:
    """The loaded robot's realism values by the preset's keys (every cylinder's, checked equal)."""
    robot = scn.plant_params
    out: dict[str, object] = {}
    for key in PRESET["plant"]:
        scope, _, rest = key.partition(".")
        if scope == "timing":
            out[key] = getattr(robot.timing, rest)
            continue
        per_cylinder = set()
        for c in robot.cylinders:
            obj = c.actuator
            for part in rest.split("."):
                obj = getattr(obj, part)
            per_cylinder.add(obj)
        assert len(per_cylinder) == 1, (key, per_cylinder)
        out[key] = per_cylinder.pop()
    return out


def test_every_preset_value_reaches_every_cylinder_and_the_sensors():
    """Each of the preset's plant keys on both cylinders of leg-hold and its timing, each of
    its sensor keys in the sensors; the ideal preset leaves every one at its ideal value."""
    hw, ideal = load_scenario("leg-hold", HW), load_scenario("leg-hold")
    assert len(hw.plant_params.cylinders) == 2
    assert _values(hw) == PRESET["plant"]
    for key, value in _values(ideal).items():
        assert value != PRESET["plant"][key] and not value, key
    for key, value in PRESET["sensors"].items():
        assert getattr(hw.sensors, key) == value, key
        assert getattr(ideal.sensors, key) != value, key
    assert "force_noise_n" not in PRESET["sensors"]  # a robot has no load cell


def test_keys_beside_the_preset_and_the_table_win(tmp_path):
    """plant.actuator.*, plant.timing.* and sensors.* beside the preset win over it (the
    arm's rule); the actuator table's own values win over the preset too, and
    plant.actuator over the table."""
    scn = load_scenario("pendulum-hold", HW + ["plant.actuator.valve.hysteresis_v=0.01",
                                               "plant.timing.control_delay_periods=0",
                                               "sensors.pressure_noise_pa=100"])
    c = scn.plant_params.cylinders[0]
    assert c.actuator.valve.hysteresis_v == 0.01
    assert c.actuator.valve.plant_area_max_m2 == PRESET["plant"]["actuator.valve.plant_area_max_m2"]
    assert scn.plant_params.timing.control_delay_periods == 0
    assert scn.sensors.pressure_noise_pa == 100.0 and scn.sensors.pressure_quantum_pa == 210.0
    table = tmp_path / "pendulum_actuators.toml"
    table.write_text((ROOT / "models" / "pendulum_actuators.toml").read_text()
                     + "\n[defaults.actuator]\nvalve.hysteresis_v = 0.02\ncylinder.tube_length_m = 0.5\n")
    sets = [f"plant.model={ROOT / 'models' / 'pendulum.xml'}", f"plant.actuators={table}"]
    c = load_scenario("pendulum-hold", sets + HW).plant_params.cylinders[0]
    assert (c.actuator.valve.hysteresis_v, c.actuator.cylinder.tube_length_m) == (0.02, 0.5)
    assert c.actuator.valve.spool_rate_v_per_s == PRESET["plant"]["actuator.valve.spool_rate_v_per_s"]
    c = load_scenario("pendulum-hold", sets + HW + ["plant.actuator.valve.hysteresis_v=0"]).plant_params.cylinders[0]
    assert c.actuator.valve.hysteresis_v == 0.0
    assert "valve.hysteresis_v" in flat_keys({"valve": {"hysteresis_v": 0}})


@pytest.mark.parametrize("sets, message", [
    (["plant.preset=hardwre"], "plant.preset = 'hardwre': must be one of ['ideal', 'hardware'] (did you mean 'hardware'?)"),
    (["plant.actuator.cylinder.stroke_m=0.1"], "a cylinder's geometry is its actuator table's"),
    (["plant.actuator.valve.hysteresis_v=-1"], "plant.actuator.valve.hysteresis_v = -1.0: must be >= 0.0 V"),
    (["plant.timing.control_delay_periods=11"], "plant.timing.control_delay_periods = 11: must be <= 10"),
    (HW + ["sensors.force_noise_n=0.1"], "a custom robot has no force sensor"),
])
def test_bad_keys_are_refused_by_name(sets, message):
    with pytest.raises(ValueError) as err:
        load_scenario("pendulum-hold", sets)
    assert message in str(err.value)


def _plant(sets, seed: int = 0):
    scn = load_scenario("pendulum-hold", sets)
    plant = build_run(scn)[0]
    plant.reset([math.radians(10.0)], np.random.default_rng(seed))
    return plant


def test_the_sensors_read_on_the_encoders_step_with_the_presets_noise():
    """At a held state, 4000 readings: the stroke the position reading implies lies on the
    6.2 µm A/D step (through MuJoCo's moment arm) and takes several values (3 µm noise); each
    pressure scatters with sd sqrt(500² + 210²/12) = 503.6 Pa (noise and A/D step) about a
    constant offset. Ideal sensors read the true values exactly."""
    n = 4000
    for sets in (HW, []):
        plant = _plant(sets)
        q, stroke, arm = plant.q[0], plant.strokes[0], plant.moment_arms()[0]
        p_true = plant.states[0, [STATE_P_A, STATE_P_B]].copy()
        reads = np.array([(m.x_m, m.p_a_pa, m.p_b_pa) for m in (plant.measure()[0] for _ in range(n))])
        implied = stroke + (reads[:, 0] - q) * arm
        if not sets:
            np.testing.assert_array_equal(reads, np.tile([q, *p_true], (n, 1)))
            continue
        steps = implied / PRESET["sensors"]["position_quantum_m"]
        assert np.max(np.abs(steps - np.round(steps))) < 1e-6
        assert len(np.unique(np.round(steps))) >= 3
        sd = math.sqrt(500.0**2 + 210.0**2 / 12)
        for k in (1, 2):
            assert np.std(reads[:, k]) == pytest.approx(sd, rel=0.05)
            assert abs(np.mean(reads[:, k]) - p_true[k - 1]) > 10.0  # the offset (sd 1.7 kPa)


def _cap_step(sets, substeps: int) -> tuple[float, float]:
    """The cap chamber's inflow (kg/s) and pressure rise (Pa) ``substeps`` (5 kHz) after the
    valve steps to 10 V from rest."""
    plant = _plant(sets)
    p0 = plant.states[0, STATE_P_A]
    for _ in range(substeps):
        plant.advance(1, np.array([10.0]))
    return float(plant.states[0, STATE_MDOT_A]), float(plant.states[0, STATE_P_A] - p0)


def test_the_valves_reduced_area_slows_a_step_response():
    """A 10 V step from rest, the preset against the preset with its valve area overridden by
    plant.actuator.valve.plant_area_max_m2 = 0 (the design area 1.05e-5 m²; every other
    effect the same): 1.6 ms in, the inflow is the area ratio 1.8e-6 / 1.05e-5 = 0.171 of the
    design area's (measured 0.194: the choked flow is linear in the area, the leak and the
    underlap's port pressures are not); over 3 ms the cap pressure rises by 0.21 of it. The
    tube's 0.8 ms delay and volume slow the design-area valve against the ideal plant's too
    (0.44 of its rise)."""
    ratio = PRESET["plant"]["actuator.valve.plant_area_max_m2"] / AREA_MAX_THESIS_M2
    design = HW + ["plant.actuator.valve.plant_area_max_m2=0"]
    (flow_hw, _), (flow_design, _) = _cap_step(HW, 8), _cap_step(design, 8)
    assert 0.9 * ratio < flow_hw / flow_design < 1.25 * ratio, (flow_hw, flow_design)
    rise_ideal, rise_hw, rise_design = (_cap_step(s, 15)[1] for s in ([], HW, design))
    assert rise_hw / rise_design < 0.3 and 0.3 < rise_design / rise_ideal < 0.6, (rise_hw, rise_design, rise_ideal)


def _run(sets, seed: int = 0, compiled: bool = True, duration_s: float = 2.0):
    scn = load_scenario("pendulum-hold", sets)
    plant, axes, events, x0 = build_run(scn)
    return run_loop(plant, axes, duration_s, events=events, seed=seed, x0=x0, compiled=compiled)


def test_the_preset_runs_in_the_compiled_ticks_reproducibly():
    """pendulum-hold under the preset (its push from 1.5 s included): every tick compiled but
    the MPC's first period (with the output delay queued), the same seed gives the same
    numbers, and the Python ticks the same bit for bit; another seed other numbers; the ideal
    run differs."""
    a, b = _run(HW), _run(HW)
    assert a.compiled_ticks >= len(a["t"]) - 10
    slow = _run(HW, compiled=False)
    assert slow.compiled_ticks == 0
    other, ideal = _run(HW, seed=1), _run([])
    for col in a.data:
        np.testing.assert_array_equal(a[col], b[col], err_msg=col)
        np.testing.assert_array_equal(a[col], slow[col], err_msg=col)
    assert not np.array_equal(a["shoulder_u"], other["shoulder_u"])
    assert not np.array_equal(a["shoulder"], ideal["shoulder"])
