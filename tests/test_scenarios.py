"""Scenarios and the one override grammar: every scenario file runs; every key the listings
print is accepted; overrides on the arm reach the physics; --help documents every command."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from pneuarm.cli import main
from pneuarm.hinge_units import from_axis
from pneuarm.scenarios.overrides import axis_prefixes, listed_plants
from pneuarm.scenarios.schema import list_scenarios, load_scenario

SCENARIOS = sorted(list_scenarios())
LISTED = sorted(listed_plants())  # the plants `pneuarm params` and `pneuarm controllers` list


def _finite(tree) -> bool:
    if isinstance(tree, dict):
        return all(_finite(v) for v in tree.values())
    return not isinstance(tree, float) or math.isfinite(tree)


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_runs_for_a_short_time(name, tmp_path, capsys):
    """As dm_control's suite test steps every domain: each file validates, runs and reports."""
    assert main(["run", "--scenario", name, "--duration", "0.5", "--no-record", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["scenario"] == name and metrics["duration_s"] == pytest.approx(0.5)
    assert _finite(metrics)
    assert "metric" in capsys.readouterr().out


def test_scenario_files_and_paths_load_the_same(tmp_path):
    from pneuarm.scenarios.schema import SCENARIO_DIR

    by_name = load_scenario("testbed-sine")
    by_path = load_scenario(SCENARIO_DIR / "testbed-sine.toml")
    assert by_name.axes["x"].controller_params == by_path.axes["x"].controller_params
    assert by_name.axes["x"].reference == by_path.axes["x"].reference


def _listed(argv, capsys) -> list[tuple[str, str]]:
    """(key, value) of every ``KEY = VALUE`` / table row a listing prints."""
    assert main(argv) == 0
    out = capsys.readouterr().out
    rows = []
    # pneuarm params: "KEY = VALUE UNIT" at the line start (the source text below, indented);
    # pneuarm controllers: "  KEY = VALUE [UNIT]"
    pattern = r"^((?:plant|sensors)\.\S+) = (\S+)" if argv[0] == "params" else r"^\s+(\S+) = (\S+)"
    for line in out.splitlines():
        m = re.match(pattern, line)
        if m:
            rows.append((m.group(1), m.group(2)))
    return rows


@pytest.mark.parametrize("plant", LISTED)
def test_every_listed_parameter_key_is_accepted(plant, capsys):
    rows = _listed(["params", "--plant", plant], capsys)
    assert len(rows) > 30
    example = listed_plants()[plant].example
    for key, value in rows:
        spec = load_scenario(example, [f"{key}={value}"])
        assert spec.plant == plant


@pytest.mark.parametrize("plant", LISTED)
def test_every_listed_controller_key_is_accepted(plant, capsys):
    rows = _listed(["controllers", "--plant", plant], capsys)
    name_keys = {k for k, _ in rows if k.endswith("controller")}
    example = load_scenario(listed_plants()[plant].example)  # one prefix per axis of the plant
    assert name_keys == {pre for pre, _ in axis_prefixes(plant)} == {f"{a.axis.prefix}controller" for a in example.axes.values()}
    current: dict[str, str] = {}
    checked = 0
    for key, value in rows:
        if key in name_keys:
            current[key] = value
            continue
        prefix = key.rsplit(".", 1)[0]
        name = current[prefix]
        scenario = "testbed-steps" if name == '"open-loop"' else listed_plants()[plant].example
        spec = load_scenario(scenario, [f"{prefix}={name}", f"{key}={value}"])
        axis = next(a for a in spec.axes.values() if f"{a.axis.prefix}controller" == prefix)
        field_ = key.rsplit(".", 1)[1]
        assert axis.controller == name.strip('"')
        written = from_axis(axis.controller_params, axis.axis.rotary)  # the keys as written
        assert getattr(written, field_) == getattr(type(written)(), field_)
        checked += 1
    assert checked > 100


def test_switching_the_controller_keeps_only_its_parameters():
    spec = load_scenario("arm-track", ["joints.theta13.controller=pid",
                                       "joints.theta13.controller.kp_nm_per_rad=40"])
    ax = spec.axes["theta13"]
    assert ax.controller == "pid" and ax.controller_params.kp_n_per_m == 40.0
    # the file's MPC parameters were dropped, not carried over or rejected
    assert not hasattr(ax.controller_params, "k_max_n_per_m")
    v2 = load_scenario("arm-track", ["joints.theta35.controller=mpc-v2"])
    assert v2.axes["theta35"].controller_params.k_max_n_per_m == 1000.0  # shared by v1 and v2
    assert v2.axes["theta35"].controller_params.f_max_n == 3.0  # the file's value


def test_types_are_kept():
    spec = load_scenario("arm-track", ["seed=7", "joints.theta13.controller.horizon=12",
                                       "joints.theta13.controller.dual_mode=true",
                                       "joints.theta13.controller.k_max_nm_per_rad=40"])
    p = spec.axes["theta13"].controller_params
    assert type(spec.seed) is int and spec.seed == 7
    assert type(p.horizon) is int and p.horizon == 12
    assert p.dual_mode is True
    assert type(p.k_max_n_per_m) is float and p.k_max_n_per_m == 40.0


def _arm_metrics(tmp_path, *sets):
    out = tmp_path / str(len(list(tmp_path.iterdir())))
    argv = ["run", "--scenario", "arm-track", "--duration", "2", "--no-record", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0
    return json.loads((out / "metrics.json").read_text())["joints"]


def test_overrides_on_the_arm_change_the_metrics(tmp_path, capsys):
    """The issue's --set examples, in the one grammar, reach the arm (they were ignored).
    Measured (2 s runs, θ13 RMSE over the last second): 0.172 deg as written; 0.256 with
    K_max = 2 N m/rad; 0.219 at twice the frequency; 8.8 with the testbed's PID gains read as
    N m/rad; 0.166 with a sixth of the valve area (PIQP). With the exact solver (DAQP, the
    default since issue 14) the run tracks better: 0.141 as written, 0.156 at twice the
    frequency."""
    base = _arm_metrics(tmp_path)
    soft = _arm_metrics(tmp_path, "joints.theta13.controller.k_max_nm_per_rad=2")
    fast = _arm_metrics(tmp_path, "joints.theta13.reference.freq_hz=0.5")
    pid = _arm_metrics(tmp_path, "joints.theta13.controller=pid")
    small_valve = _arm_metrics(tmp_path, "plant.actuator.valve.area_max_m2=1.8e-6")
    e = lambda m: m["theta13"]["rmse_deg"]  # noqa: E731
    assert e(soft) > 1.3 * e(base)  # a low stiffness bound gives way to the tracking error
    assert e(fast) > 1.05 * e(base)  # twice the speed, larger error
    assert pid["theta13"]["controller"] == "pid" and pid["theta35"]["controller"] == "mpc-v1"
    assert e(pid) > 5.0 * e(base)
    assert e(small_valve) != pytest.approx(e(base), rel=0.01)


COMMANDS = ["run", "scenarios", "controllers", "params", "bench", "experiment", "sweep", "plot"]


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_every_command_has_a_description_defaults_and_an_example(command, capsys):
    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert "examples:" in out and f"pneuarm {command}" in out.split("examples:")[1]
    description = out.split("\n\n")[1]
    assert len(description.split()) >= 3
    if command != "scenarios":  # (it has no options)
        assert "(default: " in out


def test_controllers_name_describes_one(capsys):
    assert main(["controllers", "mpc-v1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("mpc-v1:") and "\npid:" not in out
    assert "    controller.horizon = 15 [steps]" in out


def test_experiment_takes_plant_keys_of_the_one_grammar(tmp_path, capsys):
    """`experiment sine --set plant.actuator.valve.area_max_m2=1.8e-6` failed before issue 11."""
    def rmse(*sets):
        out = tmp_path / str(len(list(tmp_path.iterdir())))
        argv = ["experiment", "sine", "--controller", "pid", "--set", "experiment.duration_s=2",
                "--out", str(out)]
        for s in sets:
            argv += ["--set", s]
        assert main(argv) == 0
        return json.loads((out / "metrics.json").read_text())["metrics"]["rmse_mm"]

    base = rmse()
    # measured: 0.914 mm; 0.916 with the datasheet valve area (the force loop makes up for a
    # sixth of the flow at 1 Hz); 1.49 with a 10 kg cart
    assert rmse("plant.actuator.valve.area_max_m2=1.8e-6") != pytest.approx(base, rel=1e-3)
    assert rmse("plant.moving_mass_kg=10") > 1.3 * base


@pytest.mark.parametrize("name", ["arm-track", "testbed-sine", "pendulum-hold"])
def test_the_warm_up_leaves_the_run_as_without_it(name):
    """``simulate_scenario`` warms up on the run's own plant and controllers (so that the run's
    clock holds no compilation); the run after it equals a run on fresh objects bit for bit."""
    from pneuarm.scenarios.run import build_run, simulate_scenario
    from pneuarm.sim.loop import run_loop

    scn = load_scenario(name, ["duration_s=0.6"])
    metrics, warm, _ = simulate_scenario(scn)
    plant, axes, events, x0 = build_run(scn)
    cold = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0)
    assert metrics["timings"]["warm_up_s"] > 0.0
    for col in cold.data:
        assert np.array_equal(warm.data[col], cold.data[col], equal_nan=True), col
    assert [len(d) for d in warm.diagnostics] == [len(d) for d in cold.diagnostics]


def test_a_slow_warm_up_says_it_is_compiling(monkeypatch):
    """A warm-up that takes longer than PROGRESS_AFTER_S tells the user within that second
    that it compiles, keeps telling, and says how long it took."""
    import time

    import pneuarm.scenarios.run as run_module

    monkeypatch.setattr(run_module, "PROGRESS_AFTER_S", 0.2)
    monkeypatch.setattr(run_module, "PROGRESS_EVERY_S", 0.2)
    monkeypatch.setattr(run_module, "run_loop", lambda *a, **k: time.sleep(0.7))
    lines: list[str] = []
    wall = run_module.warm_up(load_scenario("testbed-sine"), None, [], [], None, lines.append)
    assert wall >= 0.7
    assert lines[0].startswith("compiling the compiled ticks") and len(lines) >= 3
    assert lines[-1] == f"compiled in {wall:.1f} s"
    quiet: list[str] = []
    monkeypatch.setattr(run_module, "run_loop", lambda *a, **k: None)
    run_module.warm_up(load_scenario("testbed-sine"), None, [], [], None, quiet.append)
    assert quiet == []  # a warm cache: nothing to say
