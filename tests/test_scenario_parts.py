"""What plants and event types declare for scenarios, read by a schema that knows neither by
name: the registries, a plant and an event type added from this file, events reached by
``--set``, the testbed's pushes, shaker and bound changes, results that compare byte for byte."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest

from pneuarm.cli import main
from pneuarm.params import ParamSet, TestbedParams, param
from pneuarm.plants.scenario import (
    PlantRun,
    PlantScenario,
    ScenarioAxis,
    plant_part,
    plant_parts,
    register_plant,
    unregister_plant,
)
from pneuarm.plants.testbed.plant import RANGE_MARGIN_M, Testbed
from pneuarm.scenarios.run import build_run, run_scenario, simulate_scenario
from pneuarm.scenarios.schema import SCENARIO_DIR, load_scenario, override_keys
from pneuarm.sim.events import ScenarioEvent, register_event, scenario_events, unregister_event
from pneuarm.sim.loop import run_loop

TESTBED_TOML = (SCENARIO_DIR / "testbed-sine.toml").read_text()


def _scenario(tmp_path, text: str, name: str = "s"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


# -- the registries -------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(plant_parts()))
def test_every_plant_declares_keys_axes_and_a_scenario_that_runs_its_way(name):
    """Each registered plant's example scenario loads into that plant, with the axes the plant
    declares, and its run has a Trace column for every declared axis."""
    part = plant_part(name)
    scn = load_scenario(part.example, ["duration_s=0.05"])
    assert scn.plant == name
    declared = part.axes(scn.plant_params)
    assert list(scn.axes) == [a.name for a in declared]
    for axis in declared:
        assert axis.unit in ("m", "rad") and axis.lo < axis.hi
    plant, axes, _, _ = build_run(scn)
    assert [a.name for a in plant.axes] == list(scn.axes)


@pytest.mark.parametrize("key", sorted(scenario_events()))
@pytest.mark.parametrize("plant", sorted(plant_parts()))
def test_every_event_type_is_accepted_exactly_where_its_capability_is(key, plant, tmp_path):
    """An empty ``[[key]]`` entry asks for the event's first required field on a plant with the
    capability the event type requires, and is refused by name on any other."""
    import tomllib

    part, cls = plant_part(plant), scenario_events()[key]
    example = (SCENARIO_DIR / f"{part.example}.toml").read_text()
    n = len(tomllib.loads(example).get(key, []))
    text = example.replace('"../models/', f'"{SCENARIO_DIR.parent}/models/') + f"\n[[{key}]]\n"
    path = _scenario(tmp_path, text)
    required = [f.name for f in cls.__dataclass_fields__.values() if f.metadata.get("required")]
    with pytest.raises(ValueError) as err:
        load_scenario(path)
    if not cls.requires or cls.requires in part.capabilities:
        assert f"{key}.{n}.{required[0]}: missing" in str(err.value)
    else:
        assert f"{key}: the {plant} plant has no such events" in str(err.value)


@pytest.mark.parametrize("key", sorted(scenario_events()))
def test_every_event_field_has_a_unit_a_source_and_a_default_of_its_type(key):
    cls = scenario_events()[key]
    rows = cls().rows()
    assert rows
    for name, _, unit, source in rows:
        assert unit and len(source) > 10, (key, name)


# -- a plant and an event type defined here -------------------------------------------------
@dataclass(frozen=True)
class ToyCartParams(ParamSet):
    """A cart of the testbed with one key of its own."""

    _name: ClassVar[str] = "plant"
    cart_kg: float = param(3.0, "kg", "the cart's mass (a test's toy plant)", 0.1, 50.0)


@dataclass(frozen=True)
class ToyStart(ParamSet):
    _name: ClassVar[str] = "cart"
    hold_s: float = param(0.0, "s", "a toy axis option, checked by its plant", 0.0)


class ToyCart(PlantScenario):
    """The testbed's cart under other keys: ``[cart.controller]``, ``[cart.reference]``."""

    name = "toycart"
    summary = "a test's plant"
    example = ""
    capabilities = frozenset({"taps"})

    def default_params(self):
        return ToyCartParams()

    def load(self, table, sensors):
        from pneuarm.params import SensorParams

        return ToyCartParams().with_overrides(dict(table), prefix="plant"), SensorParams().with_overrides(dict(sensors), prefix="sensors")

    def axes(self, params):
        act = TestbedParams().actuator
        return (ScenarioAxis("x", "cart.", "m", RANGE_MARGIN_M, act.cylinder.stroke_m - RANGE_MARGIN_M, act,
                             ToyStart()),)

    def check_axis(self, params, axis, options, voltage):
        if options.hold_s > 1.0:
            raise ValueError(f"cart.hold_s = {options.hold_s!r}: the toy holds at most 1 s")

    def build(self, scn):
        return PlantRun(Testbed(TestbedParams(moving_mass_kg=scn.plant_params.cart_kg), scn.sensors), (None,))

    def metrics(self, trace, plant, axes):
        return {"toy_max_x_mm": 1e3 * float(np.max(trace["x"])), "taps_heard": list(plant.taps)}


@dataclass(frozen=True)
class Tap(ScenarioEvent):
    """A toy event: at ``t_s`` the plant notes that it was tapped (``plant.taps``)."""

    _name: ClassVar[str] = "tap"
    scenario_key: ClassVar[str] = "taps"
    requires: ClassVar[str] = "taps"
    max_count: ClassVar[int] = 2
    t_s: float = param(0.0, "s", "when the tap comes (inside the run)", required=True)
    loudness: int = param(1, "-", "how loud, an integer", 1, 10)

    def for_run(self, ctx, where):
        if not 0.0 <= self.t_s < ctx.duration_s:
            raise ValueError(f"{where}.t_s = {self.t_s!r}: must lie in the run")
        return self

    @staticmethod
    def schedule(taps, plant, loop):
        plant.taps = []
        pending = sorted(t.t_s for t in taps)

        def tick(t: float) -> None:
            while pending and pending[0] <= t:
                plant.taps.append(pending.pop(0))

        return tick


TOY = """duration_s = 0.4
seed = 0
[plant]
name = "toycart"
cart_kg = 5.0
[cart]
hold_s = 0.5
[cart.controller]
name = "pid"
[cart.reference]
kind = "constant"
value_m = 0.0254
[[taps]]
t_s = 0.1
loudness = 3
"""


@pytest.fixture
def toys():
    part = register_plant(ToyCart())
    register_event(Tap)
    yield part
    unregister_plant(part.name)
    unregister_event(Tap)


def test_a_plant_and_an_event_type_from_a_test_file_need_no_edit_of_the_schema(toys, tmp_path):
    """The schema reads the toy plant's keys, axis and capability and the toy event's fields
    from their declarations: the file loads, ``--set`` reaches every key (an event's too),
    mistakes are named, and the run is the toy plant's, with its metrics."""
    path = _scenario(tmp_path, TOY)
    scn = load_scenario(path, ["taps.0.t_s=0.2", "cart.controller.kp_n_per_m=4000", "plant.cart_kg=4.0"])
    assert scn.plant == "toycart" and scn.plant_params.cart_kg == 4.0
    assert scn.axes["x"].options.hold_s == 0.5 and scn.axes["x"].controller_params.kp_n_per_m == 4000.0
    (tap,) = scn.events
    assert isinstance(tap, Tap) and tap.t_s == 0.2 and tap.loudness == 3
    import tomllib

    keys = override_keys(tomllib.loads(TOY))
    assert {"taps.0.t_s", "taps.0.loudness", "taps.1.t_s", "cart.hold_s", "plant.cart_kg"} <= set(keys)
    for sets, message in ((["taps.0.loudness=1.5"], "taps.0.loudness = 1.5: must be an integer"),
                          (["taps.0.loudnes=2"], "did you mean 'taps.0.loudness'"),
                          (["taps.0.t_s=9"], "taps.0.t_s = 9.0: must lie in the run"),
                          (["taps.1.loudness=2"], "taps.1.t_s: missing"),
                          (["cart.hold_s=2"], "cart.hold_s = 2.0: the toy holds at most 1 s"),
                          (["plant.cart_kg=0"], "plant.cart_kg = 0.0: must be >= 0.1 kg"),
                          (["plant.cartkg=3"], "did you mean 'plant.cart_kg'")):
        with pytest.raises(ValueError, match=message.replace(".", r"\.").replace("(", r"\(")):
            load_scenario(path, sets)
    metrics = run_scenario(scn)
    assert metrics["plant"] == "toycart" and metrics["taps_heard"] == [0.2]
    assert 20.0 < metrics["toy_max_x_mm"] < 40.0
    # the testbed has no taps: the capability decides, not a list in the schema
    with pytest.raises(ValueError, match="taps: the testbed plant has no such events"):
        load_scenario(_scenario(tmp_path, TESTBED_TOML + "\n[[taps]]\nt_s = 1.0\n", "tb"))


# -- events through the one grammar ---------------------------------------------------------
def test_set_reaches_every_field_of_every_event_and_appends_one():
    base = load_scenario("arm-push-link3")
    scn = load_scenario("arm-push-link3", ["pushes.0.force_n=[0.0, 0.0, -12.0]", "pushes.1.ramp_s=0.1",
                                           "pushes.2.link=link5", "pushes.2.start_s=17.0",
                                           "pushes.2.duration_s=1.0", "pushes.2.force_n=[3, 0, 0]"])
    assert len(base.events) == 2 and len(scn.events) == 3
    assert scn.events[0].force_n == (0.0, 0.0, -12.0) and scn.events[0].start_s == base.events[0].start_s
    assert scn.events[1].ramp_s == 0.1 and scn.events[2].link == "link5" and scn.events[2].force_n == (3.0, 0.0, 0.0)
    steps = load_scenario("arm-stiffness-steps", ["bound_changes.1.params.k_max_nm_per_rad=2.5"])
    # written in the joint's units, run by the controller's own field names (pneuarm.hinge_units)
    assert [e.params for e in steps.events if hasattr(e, "params")] == [{"k_max_n_per_m": 10.0}, {"k_max_n_per_m": 2.5}]
    assert load_scenario("arm-stiffness-steps", ["bound_changes.0.t_s=3"]).events[0].t_s == 3.0


def test_every_listed_event_key_is_accepted_with_its_own_value():
    """Every key ``--set`` lists for a scenario's events, set to the value the file has."""
    import tomllib

    for name in ("arm-stiffness-steps", "arm-impacts", "pendulum-hold"):
        doc = tomllib.loads((SCENARIO_DIR / f"{name}.toml").read_text())
        for key in scenario_events():
            for i, entry in enumerate(doc.get(key, [])):
                for field, value in entry.items():
                    from pneuarm.scenarios.overrides import toml_literal

                    scn = load_scenario(name, [f"{key}.{i}.{field}={toml_literal(value)}"])
                    assert scn.events == load_scenario(name).events


# -- the testbed's events -------------------------------------------------------------------
PUSH_N = 30.0


FRICTIONLESS = "[plant.actuator.friction]\nf_static_n = 0.0\nf_coulomb_n = 0.0\nc_viscous_kg_per_s = 0.0\n"


def _held(extra: str, duration_s: float = 4.0, frictionless: bool = False):
    """testbed-sine holding the cart at mid-stroke (a constant reference), with ``extra``."""
    text = TESTBED_TOML.replace("duration_s = 10.0", f"duration_s = {duration_s}")
    text = text.split("[reference]")[0] + '[reference]\nkind = "constant"\nvalue_m = 0.0254\n' + \
        "[controller]" + text.split("[controller]")[1]
    return text + (FRICTIONLESS if frictionless else "") + extra


def test_a_push_on_the_testbed_acts_on_the_cart_and_the_chambers_carry_it(tmp_path):
    """A 30 N push along +x on the cart (seals without friction, so that nothing else holds
    it): the trace's push_n shows it, the cart gives way towards +x, and once the PID's
    integral has brought it back the pressure force balances it exactly, x_f = -30 N (m a = 0).
    The same force through the shaker (force mode, stinger engaged) is balanced the same way,
    the stinger carrying it."""
    push = (f"\n[[pushes]]\nlink = \"cart\"\nstart_s = 0.5\nduration_s = 3.4\n"
            f"force_n = [{PUSH_N}, 0.0, 0.0]\nramp_s = 0.2\n")
    scn = load_scenario(_scenario(tmp_path, _held(push, frictionless=True)))
    metrics, trace, plant = simulate_scenario(scn)
    t = trace["t"]
    plateau = (t > 0.75) & (t < 3.65)
    assert np.all(trace["push_n"][plateau] == PUSH_N) and metrics["max_push_n"] == PUSH_N
    assert np.max(trace["x"][plateau] - 0.0254) > 1e-3  # it gave way before the integral caught up
    settled = (t > 3.0) & (t < 3.65)
    assert np.mean(trace["x_f"][settled]) == pytest.approx(-PUSH_N, abs=0.01)
    assert np.max(np.abs(trace["x"][settled] - 0.0254)) < 1e-6
    shaker = f"\n[[shakers]]\nmode = \"force\"\nengage_s = 0.5\nrelease_s = 3.9\nforce_n = {PUSH_N}\nramp_s = 0.2\n"
    _, shaken, _ = simulate_scenario(load_scenario(_scenario(tmp_path, _held(shaker, frictionless=True), "sh")))
    assert np.mean(shaken["x_f"][settled]) == pytest.approx(-PUSH_N, abs=0.01)
    assert np.mean(shaken["f_interaction"][settled]) == pytest.approx(PUSH_N, abs=0.01)
    assert np.all(shaken["push_n"] == 0.0) and np.all(trace["f_interaction"] == 0.0)


def test_a_push_on_the_cart_is_its_applied_force():
    """mj_applyFT at the cart's site: the slide joint's generalised force is the push's x
    component (J = [1, 0, 0] along the rail); the shaker's joint feels nothing."""
    plant = Testbed()
    plant.reset([0.0254], np.random.default_rng(0))
    plant.set_push("cart", np.array([12.5, -3.0, 7.0]))
    plant.apply_pushes()
    m = plant.model
    np.testing.assert_array_equal(plant.data.qfrc_applied[[m.joint("cart_x").dofadr[0], m.joint("shaker_x").dofadr[0]]],
                                  [12.5, 0.0])
    with pytest.raises(ValueError, match="push link 'link3': the testbed's only link is 'cart'"):
        plant.set_push("link3", np.zeros(3))


def test_a_testbed_push_is_the_same_in_the_compiled_and_the_python_ticks(tmp_path):
    push = '\n[[pushes]]\nlink = "cart"\nstart_s = 0.2\nduration_s = 0.5\nforce_n = [-20.0, 0.0, 5.0]\n'
    scn = load_scenario(_scenario(tmp_path, _held(push, 1.0)))
    traces = []
    for compiled in (True, False):
        plant, axes, events, x0 = build_run(scn)
        traces.append(run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                               compiled=compiled))
        if compiled:
            assert traces[0].compiled_ticks > 500
            np.testing.assert_array_equal(plant.data.qfrc_applied, 0.0)  # cleared after the push
    for col in traces[0].data:
        np.testing.assert_array_equal(traces[0][col], traces[1][col], err_msg=col)
    assert np.max(traces[0]["push_n"]) == pytest.approx(math.hypot(20.0, 5.0))


def test_a_shaker_holding_the_cart_in_position_mode(tmp_path):
    """Mode position: the servo holds the cart at position_m against the PID tracking
    another position; the cart stays within the stinger's and servo's compliance of it."""
    shaker = '\n[[shakers]]\nmode = "position"\nengage_s = 0.3\nposition_m = 0.02\n'
    _, trace, _ = simulate_scenario(load_scenario(_scenario(tmp_path, _held(shaker, 1.5))))
    t = trace["t"]
    late = t > 1.2
    assert np.max(np.abs(trace["x"][late] - 0.02)) < 1.5e-3  # the PID pushes back (~250 N max)
    assert np.all(trace["f_interaction"][t < 0.3] == 0.0)


def test_a_bound_change_on_a_testbed_mpc_reaches_it(tmp_path):
    """mpc-v1 on the testbed with its stiffness bound lowered mid-run: the recorded bound
    follows, in the compiled ticks as in the Python ones."""
    text = _held('\n[[bound_changes]]\nt_s = 0.5\njoint = "x"\nparams = {k_max_n_per_m = 300.0}\n', 1.0)
    scn = load_scenario(_scenario(tmp_path, text), ["controller=mpc-v1"])
    traces = []
    for compiled in (True, False):
        plant, axes, events, x0 = build_run(scn)
        traces.append(run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                               compiled=compiled))
    t = traces[0]["t"]
    k0 = scn.axes["x"].controller_params.k_max_n_per_m
    assert np.all(traces[0]["x_k_max"][t < 0.5] == k0) and np.all(traces[0]["x_k_max"][t > 0.51] == 300.0)
    for col in traces[0].data:
        np.testing.assert_array_equal(traces[0][col], traces[1][col], err_msg=col)


# -- results that compare byte for byte ------------------------------------------------------
@pytest.mark.parametrize("argv", [["run", "--scenario", "testbed-sine", "--duration", "0.5", "--no-record"],
                                  ["experiment", "sine", "--controller", "mpc-v1", "--set", "experiment.duration_s=1"]])
def test_two_identical_runs_write_the_same_metrics_file(argv, tmp_path):
    files = []
    for k in range(2):
        assert main([*argv, "--out", str(tmp_path / str(k))]) == 0
        files.append((tmp_path / str(k) / "metrics.json").read_bytes())
        timings = json.loads((tmp_path / str(k) / "timings.json").read_text())
        assert timings and all(isinstance(v, float) for v in timings.values())
    assert files[0] == files[1]
    text = files[0].decode()
    assert "wall_s" not in text and "real_time_factor" not in text and "_us" not in text


def _custom_metrics_row(metrics: dict[str, Any], k: int, axis: str) -> dict[str, Any]:
    return metrics["pushes"][k]["axes"][axis]


def test_a_push_no_controlled_joint_feels_is_not_applicable_and_overlaps_are_flagged(tmp_path):
    """pendulum-hold with a push on a free body (no controlled joint moves it: J^T F = 0) and a
    third push whose baseline second overlaps the second push: the first reports 'not
    applicable' (no stiffness, not -0), the overlap is named and not measured."""
    import shutil

    models = SCENARIO_DIR.parent / "models"
    xml = (models / "pendulum.xml").read_text()
    free = ('<body name="ball" pos="1 1 0.5" gravcomp="1"><freejoint/><geom type="sphere" size="0.02" '
            'mass="0.1" contype="0" conaffinity="0"/><site name="ball_site"/></body>')
    (tmp_path / "pendulum.xml").write_text(xml.replace("</worldbody>", free + "</worldbody>", 1))
    shutil.copy(models / "pendulum_actuators.toml", tmp_path / "pendulum_actuators.toml")
    table = (tmp_path / "pendulum_actuators.toml").read_text().replace("[links]", '[links]\nball = "ball_site"')
    (tmp_path / "pendulum_actuators.toml").write_text(table)
    text = (SCENARIO_DIR / "pendulum-hold.toml").read_text().replace("../models/", "")
    text = text.replace('link = "load"\nstart_s = 1.5', 'link = "ball"\nstart_s = 1.5', 1)
    text += '\n[[pushes]]\nlink = "load"\nstart_s = 8.2\nduration_s = 0.7\nforce_n = [0.0, 0.0, -5.0]\nramp_s = 0.1\n'
    scn = load_scenario(_scenario(tmp_path, text, "free"), ["duration_s=9.0"])
    metrics, _, _ = simulate_scenario(scn)
    free_row = _custom_metrics_row(metrics, 0, "shoulder")
    assert free_row["load"] == 0.0 and free_row["applicable"] is False
    assert free_row["stiffness"] is None and free_row["predicted"] is None
    assert _custom_metrics_row(metrics, 1, "shoulder")["applicable"] is True
    assert "flag" not in metrics["pushes"][1]
    flagged = metrics["pushes"][2]
    assert "overlaps pushes.1 [5.5, 8) s" in flagged["flag"] and "baseline [7.2, 8.2) s" in flagged["flag"]
    assert flagged["axes"]["shoulder"]["deflection"] is None and flagged["axes"]["shoulder"]["stiffness"] is None
