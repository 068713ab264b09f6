"""Gymnasium environments and suite-style loading of the arm tasks."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pneuarm.env import ENV_IDS, TASK_NAMES, load

SHORT = {"time_limit_s": 0.2}


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_registered_envs_pass_gymnasiums_checker(env_id):
    env = gym.make(env_id, **SHORT)
    check_env(env.unwrapped)  # also makes it again with render_mode="rgb_array" and renders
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
