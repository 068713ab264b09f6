"""Reference trajectories of every registered environment, recorded on main at aac5cbe (before
the environments stepped through the compiled ticks): ``tests/data/env_trajectories_aac5cbe.npz``.

Each case is an environment id, its keywords, a seed and a number of steps of random actions
(uniform over the action space, drawn from ``numpy.random.default_rng(seed)``), an episode
that runs to its end, a reset without a seed (the environment's random state goes on) and a
few more steps. Per step the plant's state is recorded (MuJoCo's qpos and qvel, the chamber
states), the observation, reward and end flags; tests/test_env_trajectories.py replays the same
actions with today's code and compares bit for bit. Only keywords that existed at aac5cbe
are used, and the actions are in the physical units of that version (volts, newtons, N m).

Regenerate (only on the commit the file is named after):

    PYTHONPATH=$PWD python tests/env_reference.py tests/data/env_trajectories_aac5cbe.npz
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np

from pneuarm.params import SensorParams
from pneuarm.sim.events import Impact, Push

NOISE = SensorParams(position_noise_m=2e-5, pressure_noise_pa=500.0)
STRIKE = (Impact("link3", 0.12, 0.3, (0.0, 0.0, 1.0)),)
PUSH = (Push("link5", 0.05, 0.1, (8.0, 0.0, -3.0), ramp_s=0.02),)

# (name, env id, keywords, seed, steps of the first episode, steps after the reset)
CASES = (
    ("tracking-voltage-pushes", "pneuarm/ArmTracking-v0",
     {"action": "voltage", "time_limit_s": 0.3, "random_push_n": 15.0, "random_push_s": 0.1}, 3, 30, 20),
    ("tracking-force-noise", "pneuarm/ArmTracking-v0",
     {"action": "force", "time_limit_s": 0.3, "sensors": NOISE}, 4, 30, 10),
    ("tracking-torque-strike", "pneuarm/ArmTracking-v0",
     {"action": "torque", "time_limit_s": 0.4, "impacts": STRIKE}, 5, 40, 10),
    ("tracking-voltage-20ms", "pneuarm/ArmTracking-v0",
     {"action": "voltage", "time_limit_s": 0.4, "control_timestep_s": 0.02, "fast_hz": 500.0,
      "pushes": PUSH}, 9, 20, 5),
    ("reaching-voltage-push", "pneuarm/ArmReaching-v0",
     {"action": "voltage", "time_limit_s": 0.3, "pushes": PUSH}, 6, 30, 10),
    ("reaching-torque-noise", "pneuarm/ArmReaching-v0",
     {"action": "torque", "time_limit_s": 0.3, "sensors": NOISE}, 7, 30, 10),
    ("reaching-force-strike", "pneuarm/ArmReaching-v0",
     {"action": "force", "time_limit_s": 0.4, "impacts": STRIKE, "random_push_n": 10.0}, 8, 40, 10),
    ("scenario-testbed-sine", "pneuarm/ScenarioTracking-v0",
     {"scenario": "testbed-sine", "sets": ["duration_s=0.3"]}, 2, 30, 10),
    ("scenario-arm-track", "pneuarm/ScenarioTracking-v0",
     {"scenario": "arm-track", "sets": ["duration_s=0.3"]}, 2, 30, 10),
    ("scenario-leg-hold", "pneuarm/ScenarioTracking-v0",
     {"scenario": "leg-hold", "sets": ["duration_s=0.3"]}, 2, 30, 10),
    ("scenario-pendulum-hold", "pneuarm/ScenarioTracking-v0",
     {"scenario": "pendulum-hold", "sets": ["duration_s=0.3"]}, 2, 30, 10),
)


def plant_state(env) -> np.ndarray:
    """qpos, qvel and the chamber states of the environment's plant, one vector."""
    u = env.unwrapped
    if hasattr(u, "dm_env"):
        data, states = u.dm_env.physics.data, u.task.states
    else:
        data, states = u.plant.data, u.plant.states
    return np.concatenate([np.array(data.qpos), np.array(data.qvel), np.ravel(states),
                           [float(data.time)]])


def flat_obs(obs) -> np.ndarray:
    if isinstance(obs, dict):
        return np.concatenate([np.ravel(obs[k]) for k in sorted(obs)])
    return np.ravel(obs)


def actions_of(case, space) -> np.ndarray:
    """The random actions of a case, in the action space of aac5cbe (physical units)."""
    _, _, _, seed, n1, n2 = case
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, (n1 + n2, *space.shape))


def run_case(case, actions: np.ndarray | None = None, **extra) -> dict[str, np.ndarray]:
    """One case's trajectory: per step the plant state, the observation, reward, end flags."""
    _, env_id, kwargs, seed, n1, n2 = case
    env = gym.make(env_id, max_episode_steps=-1, disable_env_checker=True, **kwargs, **extra)
    actions = actions_of(case, env.unwrapped.action_space) if actions is None else actions
    obs, _ = env.reset(seed=seed)
    states, observations, rewards, ends = [plant_state(env)], [flat_obs(obs)], [], []
    for k, a in enumerate(actions):
        if k == n1:
            obs, _ = env.reset()
            states.append(plant_state(env))
            observations.append(flat_obs(obs))
        obs, r, term, trunc, _ = env.step(a)
        states.append(plant_state(env))
        observations.append(flat_obs(obs))
        rewards.append(r)
        ends.append((term, trunc))
    env.close()
    return {"actions": actions, "states": np.array(states), "obs": np.array(observations),
            "rewards": np.array(rewards), "ends": np.array(ends)}


def main(path: str) -> None:
    import pneuarm.env  # noqa: F401  (registers the ids)

    out = {}
    for case in CASES:
        for key, value in run_case(case).items():
            out[f"{case[0]}/{key}"] = value
    np.savez_compressed(path, **out)


if __name__ == "__main__":
    main(sys.argv[1])
