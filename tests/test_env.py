"""The dm-control environment of the arm: conformance, equality with ArmPlant, physics, seeds."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import test_utils

from pneuarm.env import ArmTaskParams, make_env
from pneuarm.env.arm_env import HeldAction, HeldActionParams
from pneuarm.params import SensorParams
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.pneumatics.cylinder import pneumatic_force
from pneuarm.references import Constant
from pneuarm.sim.adapters import AxisAdapter, PistonAdapter
from pneuarm.sim.events import Impact, Push
from pneuarm.sim.loop import AxisLoop, run_loop

THETA0 = (0.7, -2.0)
PUSHES = [Push("link5", 0.05, 0.1, (8.0, 0.0, -3.0), ramp_s=0.02)]
IMPACTS = [Impact("link3", 0.15, 0.3, (0.0, 0.0, 1.0))]


def _fixed_env(action: str = "voltage", **kwargs):
    params = ArmTaskParams(action=action, time_limit_s=2.0)
    return make_env(seed=0, params=params, references=[Constant(THETA0[0]), Constant(THETA0[1])],
                    **kwargs)


# -- dm_env's own conformance tests, for each task and action mode ---------------------------
class TrackingVoltageConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return make_env("tracking", seed=1, params=ArmTaskParams(time_limit_s=0.1))


class ReachingTorqueConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return make_env("reaching", seed=2,
                        params=ArmTaskParams(action="torque", time_limit_s=0.1))


class TrackingForcePushConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return make_env("tracking", seed=3, params=ArmTaskParams(
            action="force", time_limit_s=0.1, random_push_n=15.0, random_push_s=0.05))


def test_voltage_actions_are_clipped_to_the_valve_range():
    """Voltages beyond the spec act as the valve's limits (spec bounds = valve range)."""
    spec = _fixed_env().action_spec()
    np.testing.assert_allclose(spec.minimum, [0.0, 0.0])
    np.testing.assert_allclose(spec.maximum, [10.0, 10.0])
    traj = []
    for u in ([12.0, -3.0], [10.0, 0.0]):
        env = _fixed_env()
        env.reset()
        traj.append([env.step(np.array(u)).observation["theta_rad"] for _ in range(5)])
    np.testing.assert_array_equal(traj[0], traj[1])


# -- force and torque references through the inner force loops -------------------------------
def test_force_mode_holding_forces_keep_the_arm_still():
    """Piston force refs = Pinocchio's holding forces: the force loop tracks them, the arm stays."""
    env = _fixed_env("force")
    task = env.task
    env.reset()
    hold = task.dynamics.holding_forces(np.asarray(THETA0))
    lo, hi = env.action_spec().minimum, env.action_spec().maximum
    assert np.all((lo < hold) & (hold < hi))
    for _ in range(50):  # 0.5 s
        ts = env.step(hold)
    f = [pneumatic_force(*task.states[i, 3:5], task.consts[i]) for i in range(2)]
    np.testing.assert_allclose(f, hold, rtol=0.02, atol=0.5)
    np.testing.assert_allclose(ts.observation["theta_rad"], THETA0, atol=0.01)
    assert np.max(np.abs(ts.observation["theta_dot_rad_per_s"])) < 0.05


def test_force_bounds_are_the_chamber_extremes():
    env = _fixed_env("force")
    c = env.task.consts[0]
    spec = env.action_spec()
    assert spec.maximum[0] == pytest.approx(c.p_s * c.area_a - c.p_e * c.area_b - c.p_atm * (c.area_a - c.area_b))
    assert spec.minimum[0] == pytest.approx(c.p_e * c.area_a - c.p_s * c.area_b - c.p_atm * (c.area_a - c.area_b))


def test_torque_mode_gravity_torque_holds_and_steps_move_the_joint():
    """tau = g(θ0) holds the arm (eq. 106 turns it into the holding piston forces); adding
    +1 N m on θ13 accelerates θ13 the positive way."""
    env = _fixed_env("torque")
    task = env.task
    env.reset()
    g = task.dynamics.gravity(np.asarray(THETA0))
    for _ in range(40):
        ts = env.step(g)
    np.testing.assert_allclose(ts.observation["theta_rad"], THETA0, atol=0.01)
    theta_hold = ts.observation["theta_rad"].copy()
    for _ in range(10):
        ts = env.step(g + np.array([1.0, 0.0]))
    assert ts.observation["theta_rad"][0] - theta_hold[0] > 0.005


# -- tasks ----------------------------------------------------------------------------------
def test_reaching_target_is_where_mujoco_puts_the_end_effector():
    """The target comes from Pinocchio's kinematics; MuJoCo at the target angles agrees."""
    env = make_env("reaching", seed=5)
    env.reset()
    task = env.task
    target = task.target_m.copy()
    task.reset_state(env.physics, task.target_theta)
    np.testing.assert_allclose(task.end_effector(), target, atol=1e-6)
    assert task.get_reward(env.physics) == pytest.approx(1.0, abs=1e-6)


def test_tracking_reward_and_compliance_penalty():
    """Reward 1 on the reference without contact; under a held push of F the observation reads
    F and the reward drops by w (F / F_scale)^2."""
    push = Push("link3", 0.0, 10.0, (0.0, 0.0, -12.0), ramp_s=0.0)
    params = ArmTaskParams(action="voltage", time_limit_s=2.0, compliance_weight=0.1, force_scale_n=10.0)
    env = make_env(seed=0, params=params, references=[Constant(THETA0[0]), Constant(THETA0[1])])
    env.reset()
    assert env.task.get_reward(env.physics) == pytest.approx(1.0)
    env = make_env(seed=0, params=params, references=[Constant(THETA0[0]), Constant(THETA0[1])],
                   pushes=[push])
    env.reset()
    ts = env.step(np.array([c.u_off for c in env.task.consts]))
    assert ts.observation["interaction_force_n"][0] == pytest.approx(12.0)
    e = (ts.observation["theta_rad"] - np.asarray(THETA0)) / env.task.tracking.error_scale_rad
    assert ts.reward == pytest.approx(np.mean(np.exp(-0.5 * e**2)) - 0.1 * 1.2**2)


def test_random_references_stay_in_range_and_start_at_the_pose():
    env = make_env(seed=11)
    task = env.task
    for _ in range(5):
        ts = env.reset()
        np.testing.assert_allclose(ts.observation["reference_rad"], ts.observation["theta_rad"], atol=1e-12)
        t = np.linspace(0, 20, 2001)
        for j, r in enumerate(task.references):
            lo, hi = task.ranges[j]
            vals = np.array([r(tt) for tt in t])
            assert lo <= vals.min() and vals.max() <= hi


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match="env.action"):
        ArmTaskParams(action="pressure")
    with pytest.raises(ValueError, match="control_timestep_s"):
        make_env(params=ArmTaskParams(control_timestep_s=0.0015))
    with pytest.raises(ValueError, match="task"):
        make_env("juggling")
    with pytest.raises(ValueError, match="perturbation link"):
        make_env(pushes=[Push("link4", 0.0, 1.0, (1.0, 0.0, 0.0))])


# -- seeds -----------------------------------------------------------------------------------
def _rollout(seed: int, n: int, action: str = "voltage") -> np.ndarray:
    env = make_env(seed=seed, params=ArmTaskParams(action=action, random_push_n=20.0))
    spec = env.action_spec()
    rng = np.random.default_rng(seed)
    out = [np.concatenate(list(env.reset().observation.values()))]
    for _ in range(n):
        out.append(np.concatenate(list(env.step(rng.uniform(spec.minimum, spec.maximum)).observation.values())))
    return np.array(out)


def test_sensor_noise_corrupts_observations_only():
    """Pressure noise of 500 Pa shows in the observation (std ~500 Pa about the chamber state);
    the dynamics under voltage actions stay those of the noiseless run."""
    clean, noisy = _fixed_env(), _fixed_env(sensors=SensorParams(pressure_noise_pa=500.0))
    clean.reset()
    noisy.reset()
    dev = []
    for _ in range(200):
        u = np.array([5.3, 5.2])
        a, b = clean.step(u), noisy.step(u)
        np.testing.assert_array_equal(a.observation["theta_rad"], b.observation["theta_rad"])
        dev.append(b.observation["pressure_pa"] - noisy.task.pressures())
    assert np.std(dev) == pytest.approx(500.0, rel=0.1)


def test_episode_has_time_limit_over_control_step_steps():
    env = make_env(seed=0, params=ArmTaskParams(time_limit_s=0.3, control_timestep_s=0.02))
    ts, n = env.reset(), 0
    while not ts.last():
        ts = env.step(np.array([c.u_off for c in env.task.consts]))
        n += 1
    assert n == 15
    assert env.physics.data.time == pytest.approx(0.3, abs=1e-9)


def test_deterministic_for_a_fixed_seed():
    a, b, c = _rollout(4, 30, "force"), _rollout(4, 30, "force"), _rollout(5, 30, "force")
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a[0] - c[0])) > 1e-3


def test_1000_random_steps_without_nan_or_warnings():
    """10 s of arm time (five episodes) under random voltages and pushes (end stops hit hard): every
    observation finite, no MuJoCo warning (composer raises PhysicsError on one)."""
    env = make_env(seed=7, params=ArmTaskParams(time_limit_s=2.0, random_push_n=20.0))
    spec = env.action_spec()
    rng = np.random.default_rng(7)
    ts = env.reset()
    for _ in range(1000):
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
        for v in ts.observation.values():
            assert np.all(np.isfinite(v))
        assert ts.first() or np.isfinite(ts.reward)
    assert not np.any(env.physics.data.warning.number)


# -- the environment is the loop: run_loop on ArmPlant, every action mode, noise on and off --
class _Replay(HeldAction):
    """The env's actions replayed as a loop controller (one value per control step)."""

    def __init__(self, output: str, values: np.ndarray) -> None:
        super().__init__(output, HeldActionParams(rate_hz=100.0))
        self.values = values

    def step(self, t, y, ref):
        return float(self.values[int(round(t * 100.0))])


NOISE = SensorParams(position_noise_m=2e-5, pressure_noise_pa=500.0)


def _actions(mode: str, n: int) -> np.ndarray:
    """Random actions about holding the arm (volts about the null, forces/torques about gravity)."""
    rng = np.random.default_rng(3)
    if mode == "voltage":
        return rng.uniform(4.6, 5.9, (n, 2))
    plant = ArmPlant()
    hold = (plant.dynamics.holding_forces(np.asarray(THETA0)) if mode == "force"
            else plant.dynamics.gravity(np.asarray(THETA0)))
    scale = np.array([20.0, 8.0]) if mode == "force" else np.array([1.0, 0.3])
    return hold + scale * rng.uniform(-1.0, 1.0, (n, 2))


def _loop_trace(mode: str, sensors: SensorParams, seed: int, actions: np.ndarray):
    plant = ArmPlant(sensors=sensors)
    axes = []
    for j in range(2):
        ctrl = _Replay("voltage" if mode == "voltage" else "force", actions[:, j])
        adapter = PistonAdapter(ctrl) if mode == "force" else AxisAdapter(ctrl)
        axes.append(AxisLoop(ctrl, Constant(THETA0[j]), adapter))
    trace = run_loop(plant, axes, len(actions) / 100.0, events=PUSHES + IMPACTS, seed=seed)
    return trace, plant


@pytest.mark.parametrize("noisy", [False, True], ids=["ideal-sensors", "sensor-noise"])
@pytest.mark.parametrize("mode", ["voltage", "force", "torque"])
def test_env_trajectory_equals_the_loop(mode, noisy):
    """Same actions, push and hand strike, same sensor noise: every control step of the
    environment equals the loop's state at that instant (angles, strokes, chamber states),
    bit for bit (the same plant code, composer's mj_step vs the kernel's)."""
    sensors = NOISE if noisy else SensorParams()
    env = _fixed_env(mode, pushes=PUSHES, impacts=IMPACTS, sensors=sensors)
    env.reset()
    task = env.task
    actions = _actions(mode, 40)  # 0.4 s: the push (0.05-0.15 s) and the strike (from 0.15 s)
    trace, plant = _loop_trace(mode, sensors, task.noise_seed, actions)
    worst = 0.0
    for k, a in enumerate(actions):
        ts = env.step(a)
        i = 10 * (k + 1) - 1  # the trace row at the end of this control step
        for j, name in enumerate(("theta13", "theta35")):
            worst = max(worst, abs(ts.observation["theta_rad"][j] - trace[name][i]),
                        abs(task.strokes()[j] - trace[name + "_stroke"][i]),
                        abs(task.states[j, 3] - trace[name + "_p_a"][i]) / 1e5,
                        abs(task.states[j, 4] - trace[name + "_p_b"][i]) / 1e5)
    assert worst == 0.0, worst
    np.testing.assert_array_equal(task.states, plant.states)
    np.testing.assert_array_equal(env.physics.data.qpos, plant.data.qpos)
    assert trace["contact_n"].max() > 1.0  # the strike happened and was compared
    if mode != "voltage":  # the force loops saw the noise: it changes the trajectory
        clean, _ = _loop_trace(mode, SensorParams(), task.noise_seed, actions)
        moved = np.max(np.abs(clean["theta13_p_a"] - trace["theta13_p_a"]))
        assert (moved > 10.0) == noisy, moved


# -- the physics steps a whole control step through the compiled ticks (issue 27) -------------
def test_a_control_step_is_one_physics_step_of_compiled_ticks():
    """composer steps the physics once per control step; LoopPhysics runs its ten 1 kHz ticks
    in compiled code (the plant's per-substep Python path is not called), and a step of n
    MuJoCo timesteps runs n / 5 ticks."""
    env = _fixed_env(pushes=PUSHES)
    env.reset()
    task, physics = env.task, env.physics
    assert task.physics_steps_per_control_step == 1
    calls = []
    task.plant.pneumatics_substep = lambda u: calls.append(u)
    for _ in range(20):
        env.step(np.array([5.6, 4.9]))
    runner = physics.runner
    assert runner.tick == 200 and runner.compiled_ticks == 200 and not calls
    assert physics.data.time == pytest.approx(0.2, abs=1e-12)
    physics.step(5)  # one fast tick of 5 substeps
    assert runner.tick == 201
    with pytest.raises(ValueError, match="nstep = 3: must be a positive multiple of the 5"):
        physics.step(3)


def test_a_mujoco_warning_in_the_ticks_is_a_physics_error():
    """A MuJoCo warning counted during a control step's ticks raises dm_control's
    PhysicsError naming it (LoopPhysics checks the counters only when they changed), and
    inside ``suppress_physics_errors`` it is logged, not raised; a step without one passes."""
    from dm_control.rl.control import PhysicsError

    env = _fixed_env()
    env.reset()
    env.step(np.full(2, 5.3))
    physics = env.physics
    loop = physics.runner.loop
    run_ticks = loop.run_ticks

    def warn(*args):
        done = run_ticks(*args)
        physics.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number += 1
        return done

    loop.run_ticks = warn
    with pytest.raises(PhysicsError, match="Warning\\(s\\) raised: mjWARN_BADQACC"):
        physics.step()
    with physics.suppress_physics_errors():
        physics.step()  # logged
    assert physics.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number == 2
    loop.run_ticks = run_ticks
    physics.step()  # no new warning: no error


def test_a_diverged_loop_is_a_physics_error():
    """A state the loop finds not finite (or a broken invariant) is dm_control's PhysicsError:
    composer raises it (or ends the episode); the Gymnasium environment ends the episode
    terminated, the violation in info["invariant"]."""
    import gymnasium as gym
    from dm_control.rl.control import PhysicsError

    from pneuarm.invariants import SimulationDiverged

    def diverge(*args):
        raise SimulationDiverged("non-finite state of arm at t = 0.0100 s")

    env = _fixed_env()
    env.reset()
    env.step(np.full(2, 5.3))
    env.physics.runner.loop.run_ticks = diverge
    with pytest.raises(PhysicsError, match="non-finite state of arm"):
        env.step(np.full(2, 5.3))
    genv = gym.make("pneuarm/ArmTracking-v0", time_limit_s=0.2)
    obs0, _ = genv.reset(seed=0)
    genv.unwrapped.dm_env.physics.runner.loop.run_ticks = diverge
    obs, reward, terminated, truncated, info = genv.step(np.full(2, 5.3))
    assert terminated and not truncated and "non-finite state" in info["invariant"]
    with pytest.raises(RuntimeError, match="call reset"):
        genv.step(np.full(2, 5.3))
    genv.reset(seed=0)
    genv.step(np.full(2, 5.3))  # a new episode steps again


@pytest.mark.parametrize("options", [
    {},  # every observable on the direct path
    {"theta_rad": {"delay": 2}, "pressure_pa": {"buffer_size": 3, "aggregator": "mean"},
     "stroke_m": {"update_interval": 2}},  # composer's schedule for these three
])
def test_observations_equal_composers_own_updater(options, monkeypatch):
    """LoopEnvironment's observation updater (a direct path for the once-per-step observables)
    gives composer's observations, as its own updater gives them, bit for bit: with sensor
    noise (the corruptors' draws in order), observables delayed, buffered, aggregated and
    updated every other step on composer's schedule, over two episodes; a value handed out is
    the caller's (a second read is a fresh array)."""
    from dm_control.composer.observation import updater

    from pneuarm.env.physics import LoopEnvironment, _ControlStepUpdater

    sensors = SensorParams(position_noise_m=3e-6, pressure_noise_pa=500.0, force_noise_n=0.1)

    def run(stock: bool) -> list:
        if stock:  # composer's own updater
            monkeypatch.setattr(LoopEnvironment, "_make_observation_updater",
                                lambda self: updater.Updater(self._task.observables, 1, True, False))
        env = make_env(seed=3, params=ArmTaskParams(time_limit_s=0.05), sensors=sensors)
        for name, opts in options.items():
            env.task.observables[name].configure(**opts)
        out, rng = [], np.random.default_rng(0)
        for _ in range(2):
            ts = env.reset()
            out.append(ts.observation)
            while not ts.last():
                ts = env.step(rng.uniform(0.0, 10.0, 2))
                out.append(ts.observation)
        made = type(env._observation_updater)
        assert made is (updater.Updater if stock else _ControlStepUpdater)
        if not stock:  # the configured ones on composer's schedule, the rest direct
            plan = env._observation_updater._plan
            assert {name for name, _, simple in plan if not simple} == set(options)
        monkeypatch.undo()
        again = env._observation_updater.get_observation()
        assert all(again[k] is not out[-1][k] for k in again)
        for k in again:
            np.testing.assert_array_equal(again[k], out[-1][k])
        return out

    mine, stock = run(False), run(True)
    assert len(mine) == len(stock) == 12
    for a, b in zip(mine, stock):
        assert list(a) == list(b)
        for k in a:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
