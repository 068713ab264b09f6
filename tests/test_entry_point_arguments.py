"""A corpus of bad arguments to the Python entry points (issue 26): each raises TypeError or
ValueError naming the argument and its value, from pneuarm's own checks, not from deep inside
a dependency (gymnasium, dm_control, numpy, MuJoCo)."""

from __future__ import annotations

import math
import re
import traceback

import gymnasium as gym
import numpy as np
import pytest

import pneuarm.env  # noqa: F401  (registers the Gymnasium ids)
from pneuarm.env import ArmGymEnv, load, make_env
from pneuarm.experiments.registry import run_experiment
from pneuarm.params import ActuatorParams, TestbedParams
from pneuarm.plants.arm.params import default_arm_params
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.plants.custom.plant import CustomPlant
from pneuarm.plants.model import ModelPlant
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.sim.events import Push
from pneuarm.sim.loop import AxisLoop, run_loop

ARM_IDS = ("pneuarm/ArmTracking-v0", "pneuarm/ArmReaching-v0")
PUSH = Push("link3", 0.1, 0.5, (1.0, 0.0, 0.0))

# (keyword, bad value, the name the message must carry) for the arm tasks' gym.make/load/make_env
ARM_KWARGS = [
    ("seed", "x", "seed"), ("seed", -1, "seed"), ("seed", 1.5, "seed"), ("seed", True, "seed"),
    ("seed", [1], "seed"), ("params", 5, "params"), ("params", {"action": "force"}, "params"),
    ("arm", 5, "arm"), ("arm", "arm", "arm"), ("actuator", 3.0, "actuator"),
    ("actuator", default_arm_params(), "actuator"), ("sensors", "noisy", "sensors"),
    ("sensors", ActuatorParams(), "sensors"), ("pushes", [5], "pushes[0]"), ("pushes", 5, "pushes"),
    ("pushes", "link3", "pushes"), ("pushes", [PUSH, None], "pushes[1]"), ("impacts", [PUSH], "impacts[0]"),
    ("impacts", {"link": "link3"}, "impacts"), ("impacts", 1, "impacts"),
    ("action", 5, "action"), ("action", "pressure", "action"), ("control_timestep_s", "x", "control_timestep_s"),
    ("control_timestep_s", -0.01, "control_timestep_s"), ("control_timestep_s", math.nan, "control_timestep_s"),
    ("fast_hz", 0.0, "fast_hz"), ("fast_hz", "1k", "fast_hz"), ("time_limit_s", 0.0, "time_limit_s"),
    ("time_limit_s", math.inf, "time_limit_s"), ("random_push_n", -1.0, "random_push_n"),
    ("random_init", "yes", "random_init"), ("pixels", 1.5, "pixels"), ("pixels_height_px", 8, "pixels_height_px"),
    ("pixels_width_px", 100.5, "pixels_width_px"), ("compliance_weight", -0.1, "compliance_weight"),
    ("no_such_option", 1, "no_such_option"), ("observe_interaction", None, "observe_interaction"),
]
TASK_KWARGS = {
    "pneuarm/ArmTracking-v0": [("tracking", 5, "tracking"), ("tracking", {"amplitude_max_rad": 0.1}, "tracking"),
                               ("references", 5, "references"), ("references", [0.1, 0.2], "references[0]"),
                               ("references", [lambda t: 0.0], "references"), ("reaching", None, "reaching")],
    "pneuarm/ArmReaching-v0": [("reaching", 5, "reaching"), ("reaching", "far", "reaching"),
                               ("tracking", None, "tracking"), ("references", [None, None], "references")],
}
GYM_CASES = [(env_id, k, v, name) for env_id in ARM_IDS for k, v, name in ARM_KWARGS + TASK_KWARGS[env_id]]
LOAD_CASES = [("tracking", k, v, name) for k, v, name in ARM_KWARGS + TASK_KWARGS["pneuarm/ArmTracking-v0"]]
SCENARIO_CASES = [
    ("scenario", 5, "scenario"), ("scenario", None, "scenario"), ("scenario", "no-such-scenario", "no-such-scenario"),
    ("sets", "duration_s=1", "sets"), ("sets", [5], "sets[0]"), ("sets", ["nosuch=1"], "nosuch"),
    ("control_hz", 300.0, "control_hz"), ("control_hz", 0.0, "control_hz"), ("control_hz", -100.0, "control_hz"),
    ("control_hz", "100", "control_hz"), ("control_hz", math.nan, "control_hz"), ("control_hz", 2000.0, "control_hz"),
    ("control_hz", True, "control_hz"), ("effort_limit", -1.0, "effort_limit"), ("effort_limit", [-1.0], "effort_limit[0]"),
    ("effort_limit", [0.0], "effort_limit[0]"), ("effort_limit", [1.0, 2.0, 3.0], "effort_limit"),
    ("effort_limit", ["x"], "effort_limit[0]"), ("effort_limit", [math.inf], "effort_limit[0]"),
    ("effort_limit", "1", "effort_limit"), ("compiled", "yes", "compiled"), ("compiled", 1, "compiled"),
    ("nosuch", 1, "nosuch"),
]
CONSTRUCTOR_CASES = [
    ("ArmGymEnv(render_mode)", lambda: ArmGymEnv(render_mode=5), "render_mode"),
    ("ArmGymEnv(render_mode human)", lambda: ArmGymEnv(render_mode="human"), "render_mode"),
    ("ArmGymEnv(task)", lambda: ArmGymEnv(task=5), "task_name"),
    ("Testbed(params)", lambda: Testbed(5), "params"), ("Testbed(params)", lambda: Testbed({"x": 1}), "params"),
    ("Testbed(sensors)", lambda: Testbed(None, "x"), "sensors"),
    ("Testbed(params=ActuatorParams)", lambda: Testbed(ActuatorParams()), "params"),
    ("ArmPlant(arm)", lambda: ArmPlant(5), "arm"), ("ArmPlant(actuator)", lambda: ArmPlant(None, "x"), "actuator"),
    ("ArmPlant(sensors)", lambda: ArmPlant(None, None, 1.0), "sensors"),
    ("ArmPlant(timing)", lambda: ArmPlant(timing=5), "timing"), ("ArmPlant(model)", lambda: ArmPlant(model=5, data=5), "model"),
    ("ArmPlant(arm=TestbedParams)", lambda: ArmPlant(TestbedParams()), "arm"),
    ("ModelPlant(params)", lambda: ModelPlant(5), "params"), ("ModelPlant(dt_sim_s)", lambda: ModelPlant(dt_sim_s=-1.0), "dt_sim_s"),
    ("ModelPlant(dt_sim_s str)", lambda: ModelPlant(dt_sim_s="2e-4"), "dt_sim_s"),
    ("ModelPlant(p_b_pa)", lambda: ModelPlant(p_b_pa=0.0), "p_b_pa"), ("ModelPlant(friction)", lambda: ModelPlant(friction="no"), "friction"),
    ("CustomPlant(robot)", lambda: CustomPlant("models/leg.xml"), "robot"), ("CustomPlant(robot None)", lambda: CustomPlant(None), "robot"),
    ("run_experiment(name)", lambda: run_experiment(5, "pid"), "name"),
    ("run_experiment(name unknown)", lambda: run_experiment("nosuch", "pid"), "nosuch"),
    ("run_experiment(controller_name)", lambda: run_experiment("sine", 5), "controller_name"),
    ("run_experiment(overrides)", lambda: run_experiment("sine", "pid", overrides=5), "overrides"),
    ("run_experiment(overrides key)", lambda: run_experiment("sine", "pid", overrides={1: 2}), "overrides"),
    ("run_experiment(operating_point)", lambda: run_experiment("sine", "pid", operating_point=[1]), "operating_point"),
    ("run_experiment(seed)", lambda: run_experiment("sine", "pid", seed="x"), "seed"),
    ("run_experiment(seed<0)", lambda: run_experiment("sine", "pid", seed=-1), "seed"),
]


def _assert_clean(excinfo, name: str) -> None:
    """The error names the argument, and its innermost frame is pneuarm's own check.

    gym.make re-raises a TypeError of the environment's constructor as a TypeError of the same
    message plus the id and kwargs (gymnasium's registration): then the error it re-raised
    (its context) is the one checked."""
    assert excinfo.type in (TypeError, ValueError), excinfo.value
    assert name in str(excinfo.value), (name, str(excinfo.value))
    exc, tb = excinfo.value, excinfo.tb
    if "gymnasium" in traceback.extract_tb(tb)[-1].filename and exc.__context__ is not None:
        exc = exc.__context__
        tb = exc.__traceback__
        assert type(exc) is excinfo.type and name in str(exc)
    frames = traceback.extract_tb(tb)
    assert "site-packages" not in frames[-1].filename, "".join(traceback.format_tb(excinfo.tb)[-3:])
    assert "/pneuarm/" in frames[-1].filename, frames[-1].filename


@pytest.mark.parametrize("env_id, key, value, name", GYM_CASES, ids=lambda x: re.sub(r" at 0x[0-9a-f]+", "", repr(x))[:40])
def test_gym_make_arm_tasks_rejects_bad_keywords(env_id, key, value, name):
    with pytest.raises((TypeError, ValueError)) as excinfo:
        gym.make(env_id, **{key: value})
    _assert_clean(excinfo, name)


@pytest.mark.parametrize("task, key, value, name", LOAD_CASES, ids=lambda x: re.sub(r" at 0x[0-9a-f]+", "", repr(x))[:40])
def test_load_and_make_env_reject_bad_keywords(task, key, value, name):
    for entry in (load, make_env):  # make_env takes the task parameters as params=
        with pytest.raises((TypeError, ValueError)) as excinfo:
            entry(task, **{key: value})
        _assert_clean(excinfo, name)


@pytest.mark.parametrize("task", [5, None, "flying", ["tracking"]])
def test_unknown_or_mistyped_task_names(task):
    for entry in (load, make_env):
        with pytest.raises((TypeError, ValueError)) as excinfo:
            entry(task)
        _assert_clean(excinfo, "task")


@pytest.mark.parametrize("key, value, name", SCENARIO_CASES, ids=lambda x: re.sub(r" at 0x[0-9a-f]+", "", repr(x))[:40])
def test_gym_make_scenario_env_rejects_bad_keywords(key, value, name):
    kwargs = {"scenario": "pendulum-hold", key: value}
    with pytest.raises((TypeError, ValueError)) as excinfo:
        gym.make("pneuarm/ScenarioTracking-v0", **kwargs)
    _assert_clean(excinfo, name)


def test_control_hz_is_named_as_control_hz():
    with pytest.raises(ValueError, match=r"control_hz = 300\.0: must divide"):
        gym.make("pneuarm/ScenarioTracking-v0", scenario="pendulum-hold", control_hz=300.0)


@pytest.mark.parametrize("label, call, name", CONSTRUCTOR_CASES, ids=[c[0] for c in CONSTRUCTOR_CASES])
def test_public_constructors_reject_bad_arguments(label, call, name):
    with pytest.raises((TypeError, ValueError)) as excinfo:
        call()
    _assert_clean(excinfo, name)


@pytest.mark.parametrize("env_id", [*ARM_IDS, "pneuarm/ScenarioTracking-v0"])
def test_reset_and_step_reject_bad_seeds_and_actions(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    try:
        for seed in ("x", -1, 1.5):
            with pytest.raises((TypeError, ValueError)) as excinfo:
                env.reset(seed=seed)
            _assert_clean(excinfo, "seed")
        env.reset(seed=0)
        n = env.action_space.shape[0]
        for action in ("x", [0.0] * (n + 1), [math.nan] * n, None, {"a": 1}):
            with pytest.raises((TypeError, ValueError)) as excinfo:
                env.step(action)
            _assert_clean(excinfo, "action")
        env.step(np.zeros(n))  # a good action still steps
    finally:
        env.close()


def test_the_corpus_is_large_enough():
    n = (len(GYM_CASES) + 2 * len(LOAD_CASES) + 8 + len(SCENARIO_CASES) + len(CONSTRUCTOR_CASES)
         + 3 * 8 + len(RUN_LOOP_CASES))
    assert n >= 200, n


def _testbed_run():
    """A plain testbed run's parts: (plant, axes) with a PID tracking a sine."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    plant, axes, _, _ = build_run(load_scenario("testbed-sine", []))
    return plant, axes


# run_loop(plant, axes, duration_s, **kwargs) and AxisLoop(controller, reference): what a
# controller author calls directly
RUN_LOOP_CASES = [
    ("plant", lambda p, a: run_loop(5, a, 0.01), "plant"),
    ("plant not a plant", lambda p, a: run_loop(object(), a, 0.01), "plant"),
    ("plant not a plant, with x0", lambda p, a: run_loop(object(), a, 0.01, x0=[0.02]), "plant"),
    ("axes", lambda p, a: run_loop(p, 5, 0.01), "axes"),
    ("axes item", lambda p, a: run_loop(p, [a[0].controller], 0.01), "axes[0]"),
    ("axes count", lambda p, a: run_loop(p, a + a, 0.01), "axis loops"),
    ("duration str", lambda p, a: run_loop(p, a, "1"), "duration_s"),
    ("duration 0", lambda p, a: run_loop(p, a, 0.0), "duration_s"),
    ("duration inf", lambda p, a: run_loop(p, a, math.inf), "duration_s"),
    ("duration nan", lambda p, a: run_loop(p, a, math.nan), "duration_s"),
    ("seed str", lambda p, a: run_loop(p, a, 0.01, seed="x"), "seed"),
    ("seed < 0", lambda p, a: run_loop(p, a, 0.01, seed=-1), "seed"),
    ("seed float", lambda p, a: run_loop(p, a, 0.01, seed=1.5), "seed"),
    ("x0 length", lambda p, a: run_loop(p, a, 0.01, x0=[0.0, 0.0]), "x0"),
    ("x0 nan", lambda p, a: run_loop(p, a, 0.01, x0=[math.nan]), "x0[0]"),
    ("x0 str", lambda p, a: run_loop(p, a, 0.01, x0="0"), "x0"),
    ("x0 out of range", lambda p, a: run_loop(p, a, 0.01, x0=[5.0]), "x0"),
    ("events", lambda p, a: run_loop(p, a, 0.01, events=5), "events"),
    ("events str", lambda p, a: run_loop(p, a, 0.01, events="push"), "events"),
    ("fast_hz 0", lambda p, a: run_loop(p, a, 0.01, fast_hz=0.0), "fast_hz"),
    ("fast_hz str", lambda p, a: run_loop(p, a, 0.01, fast_hz="1k"), "fast_hz"),
    ("fast_hz not a divisor", lambda p, a: run_loop(p, a, 0.01, fast_hz=1300.0), "fast_hz"),
    ("frame_hz", lambda p, a: run_loop(p, a, 0.01, frame_hz=-1.0), "frame_hz"),
    ("keep_diagnostics", lambda p, a: run_loop(p, a, 0.01, keep_diagnostics="yes"), "keep_diagnostics"),
    ("compiled", lambda p, a: run_loop(p, a, 0.01, compiled=1), "compiled"),
    ("on_control", lambda p, a: run_loop(p, a, 0.01, on_control=5), "on_control"),
    ("AxisLoop controller", lambda p, a: AxisLoop(5, a[0].reference), "controller"),
    ("AxisLoop reference", lambda p, a: AxisLoop(a[0].controller, 0.02), "reference"),
    ("AxisLoop adapter", lambda p, a: AxisLoop(a[0].controller, a[0].reference, "x"), "adapter"),
]


@pytest.mark.parametrize("label, call, name", RUN_LOOP_CASES, ids=[c[0] for c in RUN_LOOP_CASES])
def test_run_loop_and_axis_loop_reject_bad_arguments(label, call, name):
    plant, axes = _testbed_run()
    with pytest.raises((TypeError, ValueError)) as excinfo:
        call(plant, axes)
    _assert_clean(excinfo, name)
    run_loop(plant, axes, 0.01)  # the same parts still run
