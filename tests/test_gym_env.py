"""Gymnasium environments and suite-style loading of the arm tasks."""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pneuarm.env import ENV_IDS, TASK_NAMES, ArmGymEnv, ReachingParams, TrackingParams, load
from pneuarm.env.gym_env import EPISODE_STEPS

SHORT = {"time_limit_s": 0.2}
# what Gymnasium's checker says of physical units (normalize=False)
RAW_WARNING = re.compile(r"space (minimum|maximum) value is -?infinity|symmetric and normalized space")


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_registered_envs_pass_gymnasiums_checker(env_id):
    """Physical units: only the warnings that come with them (unbounded observations, an
    action range that is not [-1, 1]; normalize=True has none, below)."""
    env = gym.make(env_id, **SHORT)
    messages = _warnings_of(lambda: check_env(env.unwrapped))  # also renders (rgb_array)
    assert messages and all(RAW_WARNING.search(m) for m in messages), messages
    assert env.unwrapped.task_name == ENV_IDS[env_id]


@pytest.mark.parametrize("task", TASK_NAMES)
def test_load_every_task(task):
    env = load(task, seed=0, action="torque", **SHORT)
    assert env.task.params.action == "torque" and env.task.params.time_limit_s == 0.2
    ts, n = env.reset(), 0
    while not ts.last():
        ts = env.step(env.task.dynamics.gravity(ts.observation["theta_rad"]))
        n += 1
    assert n == 20  # 0.2 s at the 10 ms control step


def test_load_names_an_unknown_task_and_the_known_ones():
    with pytest.raises(ValueError, match=r"'swimming'.*reaching, tracking"):
        load("swimming")
    with pytest.raises(TypeError, match=r"unknown keyword 'target_m'"):  # as Python's own
        load("tracking", target_m=(0, 0, 0))
    with pytest.raises(ValueError, match=r"env.action = 'pwm'"):
        load("reaching", action="pwm")


def _rollout_dm(task: str, seed: int, actions: np.ndarray):
    env = load(task, seed=seed, random_push_n=15.0, **SHORT)
    obs = [env.reset().observation]
    rewards = []
    for a in actions:
        ts = env.step(a)
        obs.append(ts.observation)
        rewards.append(ts.reward)
    return obs, rewards, ts


@pytest.mark.parametrize("task", TASK_NAMES)
def test_gymnasium_and_dm_env_give_the_same_trajectory(task):
    """Same seed, same actions: every observation and reward identical, bit for bit; the
    episode ends by the time limit as Gymnasium's ``truncated``."""
    env_id = next(k for k, v in ENV_IDS.items() if v == task)
    gym_env = gym.make(env_id, random_push_n=15.0, **SHORT)
    rng = np.random.default_rng(5)
    space = gym_env.action_space
    actions = rng.uniform(space.low, space.high, (20, 2))
    obs_dm, rew_dm, last = _rollout_dm(task, 11, actions)
    obs, _ = gym_env.reset(seed=11)
    obs_gym, rew_gym, ends = [obs], [], []
    for a in actions:
        obs, r, terminated, truncated, _ = gym_env.step(a)
        obs_gym.append(obs)
        rew_gym.append(r)
        ends.append((terminated, truncated))
    for a, b in zip(obs_dm, obs_gym, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    np.testing.assert_array_equal(rew_dm, rew_gym)
    assert last.last() and ends[-1] == (False, True) and not any(any(e) for e in ends[:-1])
    moved = np.abs(obs_gym[-1]["theta_rad"] - obs_gym[0]["theta_rad"]).max()
    assert moved > 1e-3, moved  # the random voltages moved the arm: the comparison has content
    other, _ = gym_env.reset(seed=12)
    assert np.abs(other["theta_rad"] - obs_gym[0]["theta_rad"]).max() > 1e-3  # the seed matters


def test_pixel_observations_show_the_arm_from_the_front_camera():
    env = gym.make("pneuarm/ArmTracking-v0", pixels=True, pixels_height_px=64, pixels_width_px=96,
                   action="torque", **SHORT)
    obs, _ = env.reset(seed=0)
    img0 = obs["pixels"]
    assert img0.shape == (64, 96, 3) and img0.dtype == np.uint8
    assert img0.std() > 10.0  # not blank: the arm in front of the sky
    task = env.unwrapped.task
    for _ in range(10):  # no torque: the arm falls under gravity and the image changes
        obs, *_ = env.step(np.zeros(2))
    assert np.abs(obs["theta_rad"] - task.theta()).max() == 0.0
    changed = np.mean(np.any(obs["pixels"] != img0, axis=2))
    assert changed > 0.002, changed


# -- what learning libraries accept (issue 28) -------------------------------------------------
def _warnings_of(fn) -> list[str]:
    """Every warning ``fn()`` raises (Gymnasium's checker warns through ``warnings``)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn()
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_normalized_spaces_pass_the_checkers_without_warnings(env_id):
    """With normalize=True Gymnasium's check_env (which also renders) warns about nothing, and
    the spaces meet stable-baselines3's checker (its env_checker.check_env warns unless a Box
    action space is float32 in [-1, 1] and a Box observation a 1-D vector with finite bounds)."""
    env = gym.make(env_id, normalize=True, **SHORT)
    assert _warnings_of(lambda: check_env(env.unwrapped)) == []
    act, obs = env.unwrapped.action_space, env.unwrapped.observation_space
    assert act.dtype == np.float32 and np.all(act.low == -1.0) and np.all(act.high == 1.0)
    assert obs.dtype == np.float32 and obs.shape == (len(env.unwrapped.observation_names),)
    assert np.all(obs.low == -1.0) and np.all(obs.high == 1.0)


@pytest.mark.parametrize("mode", ["voltage", "force", "torque"])
def test_normalized_actions_are_the_physical_range(mode):
    """Action a in [-1, 1] is lo + (a + 1) (hi - lo) / 2 of the physical range: the normalised
    environment's trajectory equals the physical one's under the mapped actions (the same
    float64 numbers), bit for bit;
    the observation is the physical one mapped from its bounds, clipped to [-1, 1]."""
    norm = gym.make("pneuarm/ArmTracking-v0", action=mode, normalize=True, **SHORT)
    phys = gym.make("pneuarm/ArmTracking-v0", action=mode, **SHORT)
    lo, hi = phys.unwrapped.action_space.low, phys.unwrapped.action_space.high
    np.testing.assert_allclose(norm.unwrapped.action_scale.from_unit(np.array([-1.0, 1.0])),
                               [lo[0], hi[1]], rtol=1e-15)
    o_n, _ = norm.reset(seed=3)
    o_p, _ = phys.reset(seed=3)
    rng = np.random.default_rng(3)
    scale, keys = norm.unwrapped.obs_scale, list(o_p)
    for _ in range(15):
        a = rng.uniform(-1.0, 1.0, 2).astype(np.float32)
        physical = norm.unwrapped.action_scale.from_unit(a)
        np.testing.assert_allclose(physical, lo + (a.astype(np.float64) + 1.0) * (hi - lo) / 2.0,
                                   rtol=1e-14, atol=1e-12)
        o_n, r_n, *_ = norm.step(a)
        o_p, r_p, *_ = phys.step(physical)
        assert r_n == r_p
        flat = np.concatenate([o_p[k] for k in keys])
        expect = np.clip(2.0 * (flat - scale.lo) / (scale.hi - scale.lo) - 1.0, -1.0, 1.0)
        np.testing.assert_allclose(o_n, expect.astype(np.float32), rtol=0, atol=2e-7)
        assert o_n.dtype == np.float32
    np.testing.assert_array_equal(norm.unwrapped.task.states, phys.unwrapped.task.states)


def test_observation_bounds_are_the_physical_ones():
    """Joint ranges, strokes, exhaust..supply pressures; the speed bound (the work of both
    cylinders and gravity over one sweep of each range, as kinetic energy on the joint's
    largest inverse inertia) holds random full-range voltage steps with random 20 N pushes
    (2000 steps, 20 s: end stops hit hard), and is not loose by more than a factor of 3 there."""
    env = gym.make("pneuarm/ArmTracking-v0", time_limit_s=5.0, random_push_n=20.0)
    task = env.unwrapped.task
    b = task.observation_bounds()
    np.testing.assert_array_equal(b["theta_rad"][0], [lo for lo, _ in task.ranges])
    np.testing.assert_array_equal(b["stroke_m"][1], [c.stroke for c in task.consts])
    np.testing.assert_array_equal(b["pressure_pa"][0], [101325.0] * 4)
    np.testing.assert_array_equal(b["pressure_pa"][1], [c.p_s for c in task.consts for _ in (0, 1)])
    w = b["theta_dot_rad_per_s"][1]
    grid = [np.array([a, c]) for a in np.linspace(*task.ranges[0], 31) for c in np.linspace(*task.ranges[1], 31)]
    work = sum((task._torque_bound(j) + max(abs(task.dynamics.gravity(q)[j]) for q in grid))
               * np.ptp(task.ranges[j]) for j in range(2))
    inv = max(np.linalg.inv(task.dynamics.mass_matrix(q))[1, 1] for q in grid)
    assert w[1] == pytest.approx(np.sqrt(2 * work * inv), rel=1e-12)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    fastest = np.zeros(2)
    for _ in range(2000):
        obs, _, term, trunc, _ = env.step(rng.uniform(0.0, 10.0, 2))
        fastest = np.maximum(fastest, np.abs(obs["theta_dot_rad_per_s"]))
        if term or trunc:
            env.reset()
    assert np.all(fastest < w), (fastest, w)
    assert np.all(fastest > w / 3), (fastest, w)


def test_info_distance_and_success():
    """Tracking: the largest joint error (0 at the start: the references start at the pose);
    reaching: the end effector's distance to the target, small at the target angles."""
    env = gym.make("pneuarm/ArmTracking-v0", **SHORT)
    _, info = env.reset(seed=0)
    assert info == {"distance": 0.0, "is_success": True}
    task = env.unwrapped.task
    _, _, _, _, info = env.step(np.zeros(2))  # valves shut to exhaust: the arm drops
    err = np.abs(task.theta() - task.reference())
    assert info["distance"] == pytest.approx(err.max(), abs=0)
    assert info["is_success"] == (err.max() <= task.tracking.success_rad)
    env = gym.make("pneuarm/ArmReaching-v0", **SHORT)
    _, info = env.reset(seed=5)
    task = env.unwrapped.task
    assert info["distance"] == pytest.approx(np.linalg.norm(task.end_effector() - task.target_m), rel=1e-12)
    task.reset_state(env.unwrapped.dm_env.physics, task.target_theta)
    assert task.distance() < 1e-6 and task.success()


def test_reaching_reward_has_a_gradient_over_the_workspace():
    """The reward 0.5 (1 - d/D) + 0.5 exp(-d^2 / 2 (2 cm)^2) falls with the distance d
    everywhere in the workspace (slope 0.5/D, D its diameter): a 20 cm miss still earns 0.33
    and every further cm costs 0.8 % of the reward; the former 2 cm Gaussian alone gave
    2e-22 there. 1 on the target."""
    env = gym.make("pneuarm/ArmReaching-v0", **SHORT)
    env.reset(seed=2)
    task = env.unwrapped.task
    ws = task.workspace()
    assert 0.5 < ws.diameter_m < 0.7  # the arm's reach: its links' lengths
    ee = task.end_effector()
    direction = np.array([0.6, 0.0, 0.8])
    rewards = []
    for d in (0.0, 0.1, 0.2, 0.3, 0.4):
        task.target_m = ee + d * direction  # the end effector d away from the target
        assert task.distance() == pytest.approx(d, abs=1e-12)
        rewards.append(task._goal_reward())
        assert rewards[-1] == pytest.approx(0.5 * (1 - d / ws.diameter_m) + 0.5 * np.exp(-0.5 * (d / 0.02) ** 2),
                                            abs=1e-12)
    assert rewards[0] == 1.0
    np.testing.assert_allclose(-np.diff(rewards[2:]) / 0.1, 0.5 / ws.diameter_m, rtol=1e-9)
    assert rewards[2] > 0.3 and np.exp(-0.5 * (0.2 / 0.02) ** 2) < 1e-21


def test_registered_max_episode_steps_is_the_default_episode():
    for env_id in ENV_IDS:
        assert gym.spec(env_id).max_episode_steps == EPISODE_STEPS == 500
    env = gym.make("pneuarm/ArmTracking-v0")
    env.reset(seed=0)
    n, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.full(2, 5.3))
        done, n = term or trunc, n + 1
    assert n == EPISODE_STEPS and trunc  # the env's own 5 s limit and TimeLimit agree


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_render_draws_the_goal_marker(env_id):
    """render() shows the arm and, where the goal point is, the green marker: the frame with it
    differs from the one without it in a patch of green pixels."""
    import pneuarm.env.gym_env as gym_env

    env = gym.make(env_id, render_mode="rgb_array", **SHORT)
    env.reset(seed=4)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    marker = gym_env.add_target_marker
    try:
        gym_env.add_target_marker = lambda scene, point: False
        bare = env.render()
    finally:
        gym_env.add_target_marker = marker
    changed = np.any(frame != bare, axis=2)
    green = (frame[..., 1] > 150) & (frame[..., 0] < 120) & (frame[..., 2] < 120)
    assert 30 < changed.sum() < 5000 and np.sum(changed & green) > 0.5 * changed.sum()


def test_bad_new_arguments_name_the_field():
    with pytest.raises(TypeError, match="normalize = 'yes'"):
        gym.make("pneuarm/ArmTracking-v0", normalize="yes")
    with pytest.raises(ValueError, match="render_mode = 'human'"):
        ArmGymEnv("tracking", render_mode="human")
    with pytest.raises(ValueError, match="reaching.success_radius_m"):
        load("reaching", reaching=ReachingParams(success_radius_m=0.0))
    with pytest.raises(ValueError, match="reaching.linear_weight"):
        ReachingParams(linear_weight=1.5)
    with pytest.raises(ValueError, match="tracking.success_rad"):
        TrackingParams(success_rad=-1.0)
    with pytest.raises(ValueError, match=r"action\[1\] = .*nan.*must be finite"):
        env = gym.make("pneuarm/ArmTracking-v0", normalize=True, **SHORT)
        env.reset(seed=0)
        env.step(np.array([0.0, np.nan], np.float32))
