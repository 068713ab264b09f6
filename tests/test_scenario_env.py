"""The Gymnasium environment over any scenario's plant (testbed, arm, custom robots)."""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pneuarm.env  # noqa: F401  (registers the ids)
from pneuarm.env.scenario_env import (
    DEFAULT_CONTROL_HZ,
    DEFAULT_EPISODE_STEPS,
    DEFAULT_SCENARIO,
    ENV_ID,
    OBS_PER_AXIS,
    ScenarioGymEnv,
)
from pneuarm.scenarios.run import build_run
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.loop import run_loop

K = len(OBS_PER_AXIS)


@pytest.mark.parametrize("scenario", ["testbed-sine", "arm-track", "pendulum-hold", "leg-hold"])
def test_check_env_on_every_kind_of_plant(scenario):
    env = gym.make("pneuarm/ScenarioTracking-v0", scenario=scenario, sets=["duration_s=0.2"])
    with warnings.catch_warnings(record=True) as caught:  # physical units: only what comes with them
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # also makes it with render_mode="rgb_array" and renders
    raw = re.compile(r"space (minimum|maximum) value is -?infinity|symmetric and normalized space")
    assert caught and all(raw.search(str(w.message)) for w in caught)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (K * len(env.unwrapped.plant.axes),)
    done, n = False, 0
    while not done:
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and reward <= 0.0
        done, n = terminated or truncated, n + 1
    assert truncated and not terminated and n == 20  # 0.2 s at 100 Hz


def test_same_seed_same_episode_and_the_action_is_the_axis_effort():
    def rollout(seed):
        env = ScenarioGymEnv("pendulum-hold", sets=["duration_s=0.5"])
        env.reset(seed=seed)
        rng = np.random.default_rng(3)
        return np.array([env.step(env.action_space.sample() * 0 + rng.uniform(-1, 1, 1)
                                  * env.action_space.high)[0] for _ in range(50)])
    a, b = rollout(0), rollout(0)
    np.testing.assert_array_equal(a, b)
    # a positive torque on the shoulder turns it the positive way, a negative one the other
    env = ScenarioGymEnv("pendulum-hold", sets=["duration_s=0.5"])
    q0 = env.reset(seed=0)[0][0]
    up = [env.step(env.action_space.high * 0.5)[0][0] for _ in range(20)][-1]
    env.reset(seed=0)
    down = [env.step(env.action_space.low * 0.5)[0][0] for _ in range(20)][-1]
    assert up > q0 + 0.01 and down < q0 - 0.01


def test_the_env_is_the_loop():
    """Replaying the actions of the scenario's own controllers through the env reproduces
    `pneuarm run`'s trajectory: the env drives the same ClosedLoop, adapters and plant."""
    scn = load_scenario("pendulum-hold", ["duration_s=0.5"])
    plant, axes, events, x0 = build_run(scn)
    efforts: list[list[float]] = [[] for _ in axes]

    # the scenario's controllers at 100 Hz; record each control step's effort (before ff)
    for j, ax in enumerate(axes):
        step = ax.controller.step

        def wrapped(t, y, ref, step=step, j=j):
            v = step(t, y, ref)
            efforts[j].append(float(v))
            return v
        ax.controller.step = wrapped
    # every step in Python, so that each one's effort is recorded (the compiled ticks step the
    # MPC in compiled code, and equal these ticks bit for bit: tests/test_loop.py)
    trace = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                     keep_diagnostics=False, compiled=False)
    assert len(efforts[0]) == 50
    env = ScenarioGymEnv("pendulum-hold", sets=["duration_s=0.5"], effort_limit=[1e6])
    env.reset(seed=scn.seed)
    q = []
    for k in range(len(efforts[0])):
        obs = env.step([efforts[0][k]])[0]
        q.append(obs[0])
    name = plant.axes[0].name
    np.testing.assert_allclose(q, trace[name][9::10][:len(q)], rtol=0, atol=1e-12)


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="effort_limit"):
        ScenarioGymEnv("pendulum-hold", effort_limit=[1.0, 2.0])
    with pytest.raises(ValueError, match="rate_hz|control_hz"):
        ScenarioGymEnv("pendulum-hold", control_hz=0.0)
    with pytest.raises(ValueError, match="nope"):
        ScenarioGymEnv("nope")


@pytest.mark.parametrize("scenario", ["testbed-sine", "arm-track", "leg-hold"])
def test_compiled_ticks_equal_python_ticks(scenario):
    """The ticks of an action run in compiled code (ClosedLoop.run_ticks) give the episode of
    the all-Python ticks bit for bit, past the scenario's duration too (the record grows)."""
    episodes = []
    for compiled in (True, False):
        env = ScenarioGymEnv(scenario, sets=["duration_s=0.1"], compiled=compiled)
        env.reset(seed=2)
        rng = np.random.default_rng(5)
        out = [np.r_[o, r] for o, r, *_ in (env.step(rng.uniform(-0.3, 0.3, env.action_space.shape)
                                                     * env.action_space.high) for _ in range(14))]
        episodes.append(np.array(out))
        assert (env.compiled_ticks > 100) == compiled  # the path named was taken
    np.testing.assert_array_equal(episodes[0], episodes[1])
    assert np.ptp(episodes[0][:, 0]) > 0  # it moved


def test_bound_changes_of_the_scenario_are_left_out():
    """leg-hold halves the knee's stiffness bound at 4.5 s: a change of the controller the
    agent replaces, left out (it ended the episode in a ValueError before); its pushes stay."""
    env = ScenarioGymEnv("leg-hold", sets=["duration_s=4.7"])
    assert [type(e).__name__ for e in env.dropped_events] == ["BoundChange"]
    assert env.events  # the foot pushes
    env.reset(seed=0)
    done, n = False, 0
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape))
        done, n = terminated or truncated, n + 1
    assert truncated and not terminated and n == 470


# -- what learning libraries accept (issue 28) -------------------------------------------------
@pytest.mark.parametrize("scenario", ["testbed-sine", "arm-track", "leg-hold"])
def test_normalized_spaces_pass_the_checker_without_warnings(scenario):
    env = gym.make(ENV_ID, scenario=scenario, sets=["duration_s=0.2"], normalize=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    act, obs = env.unwrapped.action_space, env.unwrapped.observation_space
    assert act.dtype == obs.dtype == np.float32
    assert np.all(act.low == -1) and np.all(act.high == 1) and np.all(obs.low == -1) and np.all(obs.high == 1)


def test_pressures_are_pascal_and_the_normalized_observation_maps_the_bounds():
    """SI as the arm environments: the chamber pressures in Pa (the plant's states); the
    normalised observation is the physical one mapped from exhaust..supply, the axis range and
    the speed bound; a normalised action of 1 is the effort limit."""
    raw = ScenarioGymEnv("arm-track", sets=["duration_s=0.2"])
    norm = ScenarioGymEnv("arm-track", sets=["duration_s=0.2"], normalize=True)
    o_r, _ = raw.reset(seed=1)
    o_n, _ = norm.reset(seed=1)
    for _ in range(5):
        o_r, *_ = raw.step(0.5 * raw.effort_limit)
        o_n, *_ = norm.step(np.full(2, 0.5, np.float32))
    states = raw.plant.states
    np.testing.assert_array_equal(o_r[2::K], states[:, 3])
    np.testing.assert_array_equal(o_r[3::K], states[:, 4])
    assert 1e5 < o_r[2] < 7e5  # Pa, absolute
    lo, hi = norm.observation_bounds()
    assert lo[2] == 101325.0 and hi[2] == 6.5e5 and lo[0] == norm.plant.axes[0].lo
    np.testing.assert_allclose(o_n, np.clip(2 * (o_r - lo) / (hi - lo) - 1, -1, 1), atol=2e-7)
    np.testing.assert_array_equal(norm.action_scale.from_unit(np.ones(2)), norm.effort_limit)


def test_info_distance_and_success():
    env = ScenarioGymEnv("pendulum-hold", sets=["duration_s=0.3"])
    obs, info = env.reset(seed=0)
    assert info == {"distance": 0.0, "is_success": True}  # starts on its reference
    obs, _, _, _, info = env.step(env.action_space.high)  # full effort: off the reference
    err = abs(obs[0] - obs[4]) / env.spans[0]
    assert info["distance"] == pytest.approx(err, abs=0) and info["is_success"] == (err <= 0.02)
    for _ in range(10):
        obs, _, _, _, info = env.step(env.action_space.high)
    assert not info["is_success"]


def test_registered_max_episode_steps_is_the_default_scenarios_episode():
    assert gym.spec(ENV_ID).max_episode_steps == DEFAULT_EPISODE_STEPS
    assert DEFAULT_EPISODE_STEPS == round(load_scenario(DEFAULT_SCENARIO).duration_s * DEFAULT_CONTROL_HZ)
    assert ScenarioGymEnv().n_steps == DEFAULT_EPISODE_STEPS


@pytest.mark.parametrize("scenario", ["testbed-sine", "leg-hold"])
def test_render_draws_the_plant_at_its_reference(scenario):
    """The frame shows the plant and, translucent green, a second plant of the scenario at the
    references: without the ghost the frame differs there, in green."""
    import pneuarm.env.render as render

    env = gym.make(ENV_ID, scenario=scenario, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(env.action_space.high * 0.5)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    ghost = render.add_ghost
    try:
        render.add_ghost = lambda scene, model, data: 0
        bare = env.render()
    finally:
        render.add_ghost = ghost
    changed = np.any(frame != bare, axis=2)
    greener = frame[..., 1].astype(int) - bare[..., 1].astype(int)
    assert changed.sum() > 200 and np.mean(greener[changed]) > 5


def test_bad_new_arguments_name_the_field():
    with pytest.raises(TypeError, match="normalize = 1"):
        ScenarioGymEnv("pendulum-hold", normalize=1)
    with pytest.raises(ValueError, match="success_fraction = 0.0"):
        ScenarioGymEnv("pendulum-hold", success_fraction=0.0)
    with pytest.raises(ValueError, match="render_mode = 'human'"):
        ScenarioGymEnv("pendulum-hold", render_mode="human")
