"""Every registered environment and action mode steps as it did on aac5cbe, bit for bit: the
plant's state (MuJoCo's qpos, qvel, time and the chamber states), the observations, rewards
and end flags of ``tests/env_reference.py``'s cases (recorded there before the environments
stepped through the compiled ticks), sensor noise, pushes, strikes, a second episode on the
same random state and a record grown past the scenario's duration included.

Two changes of issue 28 are by design: ScenarioTracking-v0 observes pressures in Pa (it was
bar: the recorded values are the new ones times 1e-5, the same operation), and the reaching
reward is a new function of the same states (not compared)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from env_reference import CASES, run_case

import pneuarm.env  # noqa: F401  (registers the ids)
from pneuarm.env.scenario_env import OBS_PER_AXIS

REFERENCE = np.load(Path(__file__).parent / "data" / "env_trajectories_aac5cbe.npz")
PRESSURES = [OBS_PER_AXIS.index("p_a_pa"), OBS_PER_AXIS.index("p_b_pa")]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_trajectory_equals_aac5cbe(case):
    name, env_id = case[0], case[1]
    got = run_case(case, REFERENCE[f"{name}/actions"])
    assert len(got["states"]) == len(REFERENCE[f"{name}/states"])
    np.testing.assert_array_equal(got["states"], REFERENCE[f"{name}/states"])
    np.testing.assert_array_equal(got["ends"], REFERENCE[f"{name}/ends"])
    obs = got["obs"]
    if "Scenario" in env_id:  # Pa now, bar then
        k = len(OBS_PER_AXIS)
        for m in range(0, obs.shape[1], k):
            obs[:, [m + c for c in PRESSURES]] *= 1e-5
    np.testing.assert_array_equal(obs, REFERENCE[f"{name}/obs"])
    if "Reaching" not in env_id:
        np.testing.assert_array_equal(got["rewards"], REFERENCE[f"{name}/rewards"])
    assert np.ptp(got["states"][:, 0]) > 1e-3  # the plant moved: the comparison has content
