"""``pneuarm bench env``: the registered environments' steps per second under random actions,
against bare ``mj_step`` of the same model in the same run, single and vectorised.

Each environment is made with ``gymnasium.make`` (the wrappers a user gets) and stepped with
random actions from its action space (the arm tasks in their voltage mode: valve voltages
uniform over the valve's range), resetting when an episode ends (the resets are in the wall
time). Each timed run is bracketed by bare stepping of the same MuJoCo model (a plain Python
loop of ``mj_step`` from the environment's reset state with no actuator force,
``pneuarm.bench.sim.bare_stepping_rtf``) just before and after it; the ratio is the run's
simulated seconds per wall second over the mean of its two brackets, the median over the
repeats. Vectorised: ``gymnasium.make_vec`` with two worker processes (``AsyncVectorEnv``),
both workers' steps counted, against the same single-process bare stepping. The MPC
scenario's environment is also compared with ``run_loop`` of that scenario with its MPCs.
"""

from __future__ import annotations

import time
from typing import Any

import mujoco
import numpy as np

# (label, environment id, keywords): every registered id; ScenarioTracking-v0 on its default
# scenario and on the arm's MPC scenario
CASES = (
    ("ArmTracking-v0 (voltage)", "pneuarm/ArmTracking-v0", {"action": "voltage"}),
    ("ArmReaching-v0 (voltage)", "pneuarm/ArmReaching-v0", {"action": "voltage"}),
    ("ScenarioTracking-v0 (pendulum-hold)", "pneuarm/ScenarioTracking-v0", {"scenario": "pendulum-hold"}),
    ("ScenarioTracking-v0 (arm-track)", "pneuarm/ScenarioTracking-v0", {"scenario": "arm-track"}),
)
MPC_SCENARIO = "arm-track"  # the case compared with run_loop


def _model_and_state(env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The environment's MuJoCo model and a copy of its data (after a reset)."""
    u = env.unwrapped
    if hasattr(u, "dm_env"):
        model, data = u.dm_env.physics.model.ptr, u.dm_env.physics.data.ptr
    else:
        model, data = u.plant.model, u.plant.data
    copy = mujoco.MjData(model)
    copy.qpos[:], copy.qvel[:] = data.qpos, 0.0
    return model, copy


def _bare_rtf(model: mujoco.MjModel, start: mujoco.MjData, sim_seconds: float) -> float:
    """Bare ``mj_step`` from ``start`` (at rest, no actuator force), simulated s per wall s."""
    from pneuarm.bench.sim import bare_stepping_rtf

    data = mujoco.MjData(model)
    data.qpos[:] = start.qpos
    mujoco.mj_forward(model, data)
    return bare_stepping_rtf(model, data, sim_seconds, 0, 0.0)


def _step_rate(env, n_steps: int, rng: np.random.Generator, vector: bool = False) -> float:
    """Environment steps per wall second over ``n_steps`` random actions (each of the vector
    environment's sub-environments' steps counted)."""
    space = env.action_space
    actions = rng.uniform(space.low, space.high, (n_steps, *space.shape))
    t0 = time.perf_counter()
    for a in actions:
        if vector:
            env.step(a)
        else:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
    wall = time.perf_counter() - t0
    return n_steps * (env.num_envs if vector else 1) / wall


def _control_period_s(env) -> float:
    return float(env.unwrapped.control_period_s)


def bench_one(env_id: str, kwargs: dict[str, Any], n_steps: int, repeats: int,
              seed: int = 0) -> dict[str, Any]:
    """One environment, single: steps/s and simulated s per wall s, and the bracketed ratio
    to bare ``mj_step`` of its model."""
    import gymnasium as gym

    from pneuarm.bench.sim import bracketing

    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    model, start = _model_and_state(env)
    dt = _control_period_s(env)
    rng = np.random.default_rng(seed)
    _step_rate(env, 20, rng)  # compile and warm up
    rates, bare = [], []
    bare_s = 0.25 * n_steps * dt
    for _ in range(repeats):
        before = _bare_rtf(model, start, bare_s)
        rates.append(_step_rate(env, n_steps, rng))
        bare.append((before, _bare_rtf(model, start, bare_s)))
    env.close()
    sim_rates = [r * dt for r in rates]
    ratio = 1.0 / bracketing(bare, sim_rates)["cost_ratio"]  # env over bare, per repeat median
    return {"steps_per_s": max(rates), "sim_s_per_wall_s": max(sim_rates),
            "bare_sim_s_per_wall_s": max(max(b) for b in bare), "env_over_bare": ratio,
            "control_period_s": dt}


def bench_vector(env_id: str, kwargs: dict[str, Any], n_steps: int, repeats: int, dt: float,
                 workers: int = 2, seed: int = 0) -> dict[str, Any]:
    """The environment in ``workers`` processes (``gymnasium.make_vec``, async), control
    period ``dt`` s."""
    import gymnasium as gym

    env = gym.make_vec(env_id, num_envs=workers, vectorization_mode="async", **kwargs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    _step_rate(env, 20, rng, vector=True)
    rates = [_step_rate(env, n_steps // workers, rng, vector=True) for _ in range(repeats)]
    env.close()
    return {"steps_per_s": max(rates), "sim_s_per_wall_s": max(rates) * dt, "workers": workers}


def run_loop_rtf(scenario: str, sim_seconds: float, repeats: int) -> float:
    """``run_loop`` of ``scenario`` with its own controllers (both MPCs on arm-track), its best
    real-time factor."""
    from pneuarm.scenarios.run import simulate_scenario
    from pneuarm.scenarios.schema import load_scenario

    simulate_scenario(load_scenario(scenario, ["duration_s=0.2"]))  # compile
    best = 0.0
    for _ in range(repeats):
        metrics, _, _ = simulate_scenario(load_scenario(scenario, [f"duration_s={sim_seconds!r}"]))
        best = max(best, sim_seconds / metrics["timings"]["wall_s"])
    return best


def bench_env(out_dir=None, n_steps: int = 1500, repeats: int = 3) -> dict[str, Any]:
    """Every case of ``CASES``, single and vectorised; the MPC scenario against ``run_loop``."""
    import pneuarm.env  # noqa: F401  (registers the ids)
    from pneuarm.bench.sim import write_bench_json

    result: dict[str, Any] = {"n_steps": n_steps, "repeats": repeats, "cases": {}}
    for label, env_id, kwargs in CASES:
        single = bench_one(env_id, kwargs, n_steps, repeats)
        vector = bench_vector(env_id, kwargs, n_steps, repeats, single["control_period_s"])
        vector["over_bare"] = vector["sim_s_per_wall_s"] / single["bare_sim_s_per_wall_s"]
        result["cases"][label] = {"env_id": env_id, "kwargs": kwargs, "single": single,
                                  "vector": vector}
    mpc = next(v for v in result["cases"].values() if v["kwargs"].get("scenario") == MPC_SCENARIO)
    rtf = run_loop_rtf(MPC_SCENARIO, n_steps * mpc["single"]["control_period_s"], repeats)
    result["run_loop"] = {"scenario": MPC_SCENARIO, "real_time_factor": rtf,
                          "env_over_run_loop": mpc["single"]["sim_s_per_wall_s"] / rtf}
    write_bench_json(out_dir, result)
    return result


def format_table(result: dict[str, Any]) -> str:
    """The result as a markdown table and the run_loop line."""
    rows = ["| environment | steps/s | simulated s / wall s | bare mj_step, same model | env / bare "
            "| 2 workers: steps/s | 2 workers / bare |",
            "|---|---|---|---|---|---|---|"]
    for label, c in result["cases"].items():
        s, v = c["single"], c["vector"]
        rows.append(f"| {label} | {s['steps_per_s']:.0f} | {s['sim_s_per_wall_s']:.1f} | "
                    f"{s['bare_sim_s_per_wall_s']:.1f} | {100 * s['env_over_bare']:.0f} % | "
                    f"{v['steps_per_s']:.0f} | {100 * v['over_bare']:.0f} % |")
    r = result["run_loop"]
    rows.append("")
    rows.append(f"run_loop of {r['scenario']} with its MPCs: {r['real_time_factor']:.1f}x real time; "
                f"ScenarioTracking-v0 on it / run_loop: {r['env_over_run_loop']:.2f}")
    return "\n".join(rows)
