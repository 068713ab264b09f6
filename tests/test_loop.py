"""The one closed loop over the Plant protocol: the same run_loop drives the testbed, the arm
and the MPC's model plant; its rate checks; events go through the plant API."""

import math
import os

import numpy as np
import pytest

from pneuarm.control import make_controller
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.plants.model import ModelPlant
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.pneumatics.cylinder import pneumatic_force
from pneuarm.references import Constant
from pneuarm.signals import axis_columns
from pneuarm.sim.adapters import JointAdapter
from pneuarm.sim.events import BoundChange, Impact, Push, Shaker
from pneuarm.sim.loop import AxisLoop, run_loop

THETA0 = (0.7, -2.0)


def _axes(plant):
    """PID on every axis holding its start (joint units and gravity feedforward on the arm)."""
    if isinstance(plant, ArmPlant):
        out = []
        for q in THETA0:
            ctrl = make_controller("pid", {"kp_n_per_m": 60.0, "ki_n_per_m_s": 0.0, "kd_ns_per_m": 2.0})
            out.append(AxisLoop(ctrl, Constant(q), JointAdapter(ctrl, "gravity")))
        return out
    return [AxisLoop(make_controller("pid"), Constant(0.0254))]


@pytest.fixture(scope="module", params=["testbed", "arm", "model"])
def run(request):
    plant = {"testbed": Testbed, "arm": ArmPlant, "model": ModelPlant}[request.param]()
    fast = 100.0 if request.param == "model" else 1000.0
    return plant, run_loop(plant, _axes(plant), 0.5, fast_hz=fast)


def test_every_plant_gets_the_same_trace_layout(run):
    plant, tr = run
    assert tr.axes == tuple(ax.name for ax in plant.axes)
    for name in tr.axes:
        assert set(axis_columns(name)) <= set(tr.data)
    n = len(tr["t"])
    assert all(len(v) == n for v in tr.data.values())
    np.testing.assert_allclose(np.diff(tr["t"]), tr.dt_s, rtol=1e-9)
    assert tr.duration_s == pytest.approx(0.5) and tr["t"][-1] == pytest.approx(0.5)


def test_recorded_force_is_eq9_of_the_recorded_pressures(run):
    """Two computations of the piston force: the plant's state vs eq. 9 on its pressures."""
    plant, tr = run
    for j, name in enumerate(tr.axes):
        f9 = pneumatic_force(tr[name + "_p_a"], tr[name + "_p_b"], plant.consts[j])
        np.testing.assert_allclose(tr[name + "_f"], f9, rtol=1e-9, atol=1e-6)


def test_every_plant_holds_its_set_point(run):
    """A held set point: the axes stay near the start, and the force loop tracks its reference."""
    plant, tr = run
    for name in tr.axes:
        err = np.abs(tr[name] - tr[name + "_ref"])
        tol = 0.02 if plant.axes[0].unit == "rad" else 1e-3
        assert err.max() < tol, (plant.name, name, err.max())
        assert np.all(np.isfinite(tr[name + "_f_ref"]))


def test_fast_rate_must_divide_the_physics_rate_on_every_plant():
    for plant in (Testbed(), ArmPlant()):
        with pytest.raises(ValueError, match="fast_hz = 3000"):
            run_loop(plant, _axes(plant), 0.1, fast_hz=3000.0)
    with pytest.raises(ValueError, match="fast_hz = 300"):
        run_loop(ModelPlant(), _axes(ModelPlant()), 0.1, fast_hz=300.0)


def test_controller_rate_must_divide_the_fast_rate_on_every_plant():
    tb = Testbed()
    with pytest.raises(ValueError, match="x controller rate_hz = 333"):
        run_loop(tb, [AxisLoop(make_controller("pid", {"rate_hz": 333.0}), Constant(0.02))], 0.1)
    arm = ArmPlant()
    axes = _axes(arm)
    slow = make_controller("pid", {"rate_hz": 300.0})
    axes[1] = AxisLoop(slow, Constant(THETA0[1]), JointAdapter(slow))
    with pytest.raises(ValueError, match="theta35 controller rate_hz = 300"):
        run_loop(arm, axes, 0.1)


def test_bad_runs_name_what_is_wrong():
    tb = Testbed()
    with pytest.raises(ValueError, match="duration_s = -1"):
        run_loop(tb, _axes(tb), -1.0)
    with pytest.raises(ValueError, match="1 axis loops for the 2 axes"):
        run_loop(ArmPlant(), _axes(tb), 0.1)
    with pytest.raises(ValueError, match="the testbed.s only link is .cart."):
        run_loop(tb, _axes(tb), 0.1, events=[Push("link3", 0.0, 0.1, (1.0, 0.0, 0.0))])
    with pytest.raises(ValueError, match="bound change joint = 'theta99'"):
        run_loop(ArmPlant(), _axes(ArmPlant()), 0.1, events=[BoundChange(0.0, "theta99", {})])
    with pytest.raises(ValueError, match="perturbation link 'link4'"):
        run_loop(ArmPlant(), _axes(ArmPlant()), 0.1, events=[Impact("link4", 0.0, 0.3, (0, 0, 1))])
    with pytest.raises(ValueError, match="a shaker needs the testbed"):
        run_loop(ModelPlant(), _axes(ModelPlant()), 0.1, fast_hz=100.0,
                 events=[Shaker("force", lambda t: 1.0)])


def test_push_acts_through_the_plant_and_shows_in_the_trace():
    """A held 12 N push on link 3: the trace's push force reads 12 N while it acts, the joint
    gives way under it (the PID is soft), and the arm returns afterwards."""
    arm = ArmPlant()
    push = Push("link3", 0.2, 0.4, (0.0, 0.0, -12.0), ramp_s=0.0)
    tr = run_loop(arm, _axes(arm), 1.0, events=[push])
    t = tr["t"]
    during = (t > 0.25) & (t < 0.55)
    np.testing.assert_allclose(tr["push_n"][during], 12.0)
    assert np.all(tr["push_n"][(t < 0.19) | (t > 0.62)] == 0.0)
    quiet = np.abs(tr["theta13"] - THETA0[0])[t < 0.2].max()
    assert np.abs(tr["theta13"] - THETA0[0])[during].max() > 5 * max(quiet, 1e-4)
    assert len(tr.disturbance_windows) == 1
    assert tr.disturbance_windows[0] == pytest.approx((0.2, 0.6))
    assert math.isnan(tr["theta13_k_max"][0])  # PID has no stiffness bound


# -- the compiled ticks (pneuarm.sim.compiled) ----------------------------------------------
def _scenario_traces(name, sets=()):
    """A scenario's trace with the ticks between controller steps compiled and all in Python."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    traces = []
    for compiled in (True, False):
        plant, axes, events, x0 = build_run(load_scenario(name, list(sets)))
        scn = load_scenario(name, list(sets))
        traces.append(run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                               compiled=compiled))
    return traces


@pytest.mark.parametrize(("name", "sets", "fraction"), [
    ("testbed-sine", ("duration_s=1.0",), 0.99),             # PID + force PID
    # open-loop voltage (a held input) at 100 Hz (at its 1 kHz every tick is a Python
    # controller's, and a one-tick span runs in Python: MIN_COMPILED_TICKS)
    ("testbed-steps", ("duration_s=0.5", "controller.rate_hz=100"), 0.99),
    ("testbed-steps", ("duration_s=0.3",), 0.0),
    ("testbed-sine", ("duration_s=0.5", "controller=smc"), 0.99),  # valve-area output
    # two MPCs, joint adapters, frames (the first 20 ticks Python: the MPCs step compiled from
    # their third step on, and the loop waits for both)
    ("arm-track", ("duration_s=1.0",), 0.97),
    ("arm-stiffness-steps", ("duration_s=3.0",), 0.99),      # bound changes
    ("pendulum-lift", ("duration_s=1.0",), 0.99),            # a custom robot (tendon cylinder)
    ("leg-hold", ("duration_s=1.0",), 0.99),                 # a two-joint custom robot
    ("testbed-sine-noisy", ("duration_s=0.3",), 0.99),       # noisy sensors, their stream
    ("arm-track", ("duration_s=0.3", "sensors.velocity=differentiated"), 0.9),  # per-tick filter
    # the realism layer: sensors (noise, A/D steps, transducers, differentiated velocity) and
    # the output delay of a rate transition
    ("testbed-sine", ("duration_s=1.0", "plant.preset=hardware"), 0.99),
    ("arm-track", ("duration_s=1.0", "plant.preset=hardware"), 0.97),
    # ... with every timing effect (delay ticks, jitter, lost steps) and a filtered velocity
    ("arm-track", ("duration_s=1.0", "plant.preset=hardware", "plant.timing.delay_ticks=2",
                   "plant.timing.jitter_ticks=3", "plant.timing.overrun_probability=0.2",
                   "sensors.velocity_cutoff_hz=40"), 0.97),
    ("testbed-sine", ("duration_s=0.5", "plant.preset=hardware", "controller=mpc-v1"), 0.95),
    ("pendulum-hold", ("duration_s=1.0", "sensors.position_noise_m=3e-6",
                       "sensors.pressure_noise_pa=500", "sensors.position_quantum_m=6e-6",
                       "sensors.pressure_quantum_pa=210", "sensors.pressure_offset_pa=1700",
                       "sensors.pressure_cutoff_hz=160", "sensors.velocity=differentiated"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "plant.preset=hardware", "controller=smc"), 0.0),  # a
    # held input under output timing: Python
    # the impedance controller's compiled step (its Kalman filter; eq. 50 and the simple form),
    # on a piston axis with noisy sensors and on the arm's joints (joint adapters, gravity
    # feedforward); with the difference estimator it steps in Python
    ("testbed-sine", ("duration_s=1.0", "controller=impedance", "plant.preset=hardware"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "controller=impedance", "controller.form=simple"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "controller=impedance", "controller.estimator=fd"), 0.85),
    ("arm-track", ("duration_s=1.0", "joints.theta13.controller=impedance",
                   "joints.theta35.controller=impedance"), 0.99),
    # LQT's compiled step (the Kalman filter, the reference's jerk from its compiled program,
    # the integral's anti-windup); its force limit reached; the tracked position alone
    ("testbed-sine", ("duration_s=1.0", "controller=lqt", "plant.preset=hardware"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "controller=lqt", "controller.force_limit_n=5"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "controller=lqt", "controller.reference_states=position"), 0.99),
    ("arm-track", ("duration_s=1.0", "joints.theta13.controller=lqt",
                   "joints.theta35.controller=lqt"), 0.99),
    # SMC's compiled step (eq. 57 through force_rate_terms, the valve area's voltage in the
    # ticks): noisy sensors, x'' from the estimator, a chattering gain past +-A_max
    ("testbed-sine", ("duration_s=1.0", "controller=smc", "sensors.position_noise_m=3e-6",
                      "sensors.pressure_noise_pa=500"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "controller=smc", "controller.acceleration=estimator"), 0.99),
    ("testbed-sine", ("duration_s=0.5", "controller=smc", "controller.lambda_per_s=150",
                      "controller.k_sat_m2=3e-6"), 0.99),
])
def test_compiled_ticks_give_the_python_loops_trace_bit_for_bit(name, sets, fraction):
    """The same run with the ticks between controller steps compiled and with every tick in
    Python: every trace column and frame equal bit for bit (the sensors' and the output
    timing's random streams drawn in the same order in both); the compiled share as expected
    (all but the controller ticks' heads run compiled)."""
    fast, slow = _scenario_traces(name, sets)
    assert slow.compiled_ticks == 0
    n = len(fast["t"])
    if fraction:
        assert fast.compiled_ticks >= fraction * n
    else:
        assert fast.compiled_ticks == 0
    assert fast.compiled_ticks < n + 1
    assert set(fast.data) == set(slow.data)
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert np.array_equal(fast.frames, slow.frames)
    assert len(fast.frame_qpos) == len(fast.frame_qpos_t) == math.ceil(n / 20)  # 50 Hz
    assert np.array_equal(fast.frame_qpos, slow.frame_qpos)  # the recording's body poses
    untimed = [[{k: v for k, v in m.items() if "_us" not in k} for m in t.run_metrics] for t in (fast, slow)]
    assert untimed[0] == untimed[1]


@pytest.mark.parametrize(("sets", "calls", "python_ticks"), [
    ((), 8, 0),                       # the PID's ticks compiled: a call per COMPILED_SPAN_S
    # a controller stepped in Python (the difference estimator: ``compiles()`` False): a call
    # per period from the first one (the loop waits for a compiled step only where one comes)
    (("controller=impedance", "controller.estimator=fd"), 200, 0),
    (("controller=impedance",), 8, 0),  # its first step in Python (the Kalman filter's start)
    (("controller=lqt",), 8, 0),
    (("controller=smc",), 8, 0),        # a valve-area output: the valve inverse in the ticks
    (("controller.rate_hz=250",), 8, 0),
])
def test_position_pid_steps_in_the_compiled_ticks(runner_calls, sets, calls, python_ticks):
    """testbed-sine's position PID steps inside the compiled ticks (the same compiled step as
    its Python ``step``, on the reference's compiled form): 2 s in 8 runner calls (0.25 s
    each, so that Ctrl-C is heard), the trace and the PID's final state equal the all-Python
    loop's bit for bit; so do the impedance, LQT and SMC controllers. A controller without a
    compiled form ends the compiled ticks at each of its periods."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    scn = load_scenario("testbed-sine", ["duration_s=2.0", *sets])
    traces, states = [], []
    for compiled in (True, False):
        runner_calls[0] = 0
        plant, axes, events, x0 = build_run(scn)
        traces.append(run_loop(plant, axes, scn.duration_s, seed=scn.seed, x0=x0,
                               compiled=compiled))
        states.append(np.array(getattr(axes[0].controller, "state", [])))
        assert runner_calls[0] == (calls if compiled else 0)
    fast, slow = traces
    assert fast.compiled_ticks == len(fast["t"]) - python_ticks
    assert np.array_equal(states[0], states[1])
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert np.sqrt(np.mean((fast["x"] - fast["x_ref"]) ** 2)) < 2e-3  # it tracks the sine


def _assert_same_diagnostics(a, b) -> None:
    """Every controller step's diagnostics equal (keys in order, values and their types; the
    plans bit for bit), but the solve times."""
    assert [len(axis) for axis in a.diagnostics] == [len(axis) for axis in b.diagnostics]
    for axis_a, axis_b in zip(a.diagnostics, b.diagnostics):
        for da, db in zip(axis_a, axis_b):
            assert list(da) == list(db)
            for key, va in da.items():
                if key != "solve_us":
                    vb = db[key]
                    assert type(va) is type(vb), (da["t"], key)
                    if isinstance(va, str):
                        assert va == vb, (da["t"], key)
                    else:
                        assert np.array_equal(va, vb, equal_nan=True), (da["t"], key, va, vb)


@pytest.mark.parametrize(("name", "sets", "calls"), [
    # both MPCs compiled from their third step (the first sets DAQP up, the second makes its
    # first lean step): the first two periods Python, then a call per COMPILED_SPAN_S
    ("arm-track", (), 8),
    # DAQP capped at 8 iterations: solves fail inside the compiled ticks and are finished in
    # Python in the middle of their tick (θ13: DAQP's retry or PIQP's rescue; θ35, PIQP
    # capped at 3 iterations too: the fallback)
    ("arm-track", ("joints.theta13.controller.daqp_iter_limit=8",
                   "joints.theta35.controller.daqp_iter_limit=8",
                   "joints.theta35.controller.max_iter=3"), None),
    # cross-joint terms: Python (after the wait for the compiled steps)
    ("arm-track", ("joints.theta13.feedforward=full",), 199),
    ("testbed-sine", ("controller=mpc-v1",), 8),  # the testbed: the cart is the piston
    ("testbed-sine", ("controller=mpc-v2",), 8),
    # not lean: the ticks wait three periods for its compiled step, then a call per period
    ("testbed-sine", ("controller=mpc-v1", "controller.dual_mode=true"), 197),
    # custom robots: MuJoCo's moment arms and gravity loads in compiled code (one axis, two
    # axes, the hardware preset's sensors and timing); the cross-joint terms: Python
    ("pendulum-hold", (), 8),
    ("leg-hold", (), 8),
    ("pendulum-hold", ("plant.preset=hardware",), 8),
    ("leg-hold", ("joints.hip.feedforward=full",), 199),
])
def test_mpcs_step_in_the_compiled_ticks(runner_calls, name, sets, calls):
    """The MPCs step inside the compiled ticks (``mpc_compiled_step``; on the arm through the
    joint adapter and the arm's compiled control state) once DAQP's C model is set up: 2 s
    in 8 runner calls instead of 200; the trace, every step's diagnostics (but the solve
    time) and the run metrics equal the all-Python loop's bit for bit, also when solves
    fail inside the compiled ticks and are finished in Python."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    scn = load_scenario(name, ["duration_s=2.0", *sets])
    traces, counts, ctrls = [], [], []
    for compiled in (True, False):
        runner_calls[0] = 0
        plant, axes, events, x0 = build_run(scn)
        traces.append(run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                               compiled=compiled))
        counts.append(runner_calls[0])
        ctrls.append([ax.controller for ax in axes])
    fast, slow = traces
    for fast_c, slow_c in zip(*ctrls):  # the lean kernel's own clock: one entry per step it
        assert len(fast_c.kernel_us) == len(slow_c.kernel_us)  # made whole, in both loops
        if calls == 8:  # every step lean but the first (DAQP's set-up): the kernel's time
            kernel, solve = np.array(fast_c.kernel_us), np.array(fast_c.solve_us)
            assert len(kernel) == len(solve) - 1 == 199  # contains its DAQP update + solve
            assert np.all(kernel > solve[1:]) and np.all(kernel < 1e5)
            assert fast_c.run_metrics()["mpc_kernel_us_median"] == np.median(kernel)
    assert counts[1] == 0
    if calls is not None:
        assert counts[0] == calls
    else:  # handed back at the failing ticks: a call after each
        m13, m35 = fast.run_metrics
        assert m13["mpc_solver_rescues"] > 10
        assert m35["mpc_fallback_steps"] > 10
        assert counts[0] > 100
    assert fast.compiled_ticks >= 0.85 * len(fast["t"])
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert np.array_equal(fast.frames, slow.frames)
    _assert_same_diagnostics(fast, slow)
    untimed = [[{k: v for k, v in m.items() if "_us" not in k} for m in t.run_metrics] for t in traces]
    assert untimed[0] == untimed[1]
    assert len(fast.diagnostics[0]) == 200 and "plan_x_m" in fast.diagnostics[0][-1]


def test_position_pid_step_is_the_pid_of_section_4_2_1():
    """The compiled PID step against the plain Python PID it replaced (filtered derivative,
    saturation, conditional and clamped integral), on random positions and references that
    saturate it now and then: equal bit for bit."""
    from pneuarm.control.pid import position_pid_step

    kp, ki, kd, fc, lim, dt = 6000.0, 30000.0, 80.0, 25.0, 250.0, 0.01
    alpha = 1.0 - math.exp(-2 * math.pi * fc * dt)
    g = np.array([kp, ki, kd, alpha, dt, lim])
    z = np.array([0.0, math.nan, 0.0])
    integral, prev_x, dx_filt = 0.0, None, 0.0
    rng = np.random.default_rng(3)
    saturated = 0
    for _ in range(500):
        x, r, r_dot = rng.normal(0.02, 0.02), rng.normal(0.02, 0.02), rng.normal(0.0, 0.1)
        e = r - x
        if prev_x is None:
            prev_x = x
        dx_filt += alpha * ((x - prev_x) / dt - dx_filt)
        prev_x = x
        f = kp * e + kd * (r_dot - dx_filt) + integral
        f_sat = min(max(f, -lim), lim)
        if f == f_sat or (e > 0) != (f > 0):
            integral += ki * e * dt
            integral = min(max(integral, -lim), lim)
        saturated += f != f_sat
        assert position_pid_step(g, z, r, r_dot, x) == f_sat
        assert (z[0], z[1], z[2]) == (integral, prev_x, dx_filt)
    assert 50 < saturated < 450


@pytest.mark.parametrize(("name", "duration"), [("arm-push-link3", 7.0), ("pendulum-hold", 4.5)])
def test_pushes_run_compiled_and_equal_the_python_ticks(name, duration):
    """A push (ramp, hold, ramp down, at the moving site) runs in the compiled ticks: every tick
    is compiled (but the MPCs' first two periods, 20 ms, before their compiled step is ready),
    and the trace equals the all-Python loop's bit for bit."""
    fast, slow = _scenario_traces(name, (f"duration_s={duration}",))
    assert (fast["push_n"] > 0).sum() > 1000  # the push is in the run
    assert fast.compiled_ticks >= len(fast["t"]) - 20
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col


@pytest.mark.parametrize("name", ["arm-impacts", "arm-impacts-pid"])
def test_hand_strikes_run_in_python_and_the_rest_compiled(name):
    """A strike of the hand (4.0 s) moves it every tick in Python, the contact force traced;
    the ticks before and after it, the hand parked (where it does not collide), run compiled.
    The trace equals the all-Python loop's bit for bit."""
    fast, slow = _scenario_traces(name, ("duration_s=4.6",))
    assert fast["contact_n"].max() > 5.0  # the strike is in the run
    strike = fast["hand_x"] != fast["hand_x"][0]
    assert 0 < strike.sum() < 0.2 * len(fast["t"])
    assert fast.compiled_ticks >= 0.9 * (len(fast["t"]) - strike.sum())
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col


def test_two_links_pushed_at_once_compiled_as_in_python():
    """Overlapping pushes on link 5 (first) and link 3: the compiled pushes sum and apply them
    as the Python ticks do (same order), bit for bit; the summed magnitude is traced."""
    events = (Push("link5", 0.1, 0.3, (0.0, 0.0, -5.0), ramp_s=0.05),
              Push("link3", 0.2, 0.3, (3.0, 0.0, 0.0), ramp_s=0.05))
    traces = []
    for compiled in (True, False):
        plant = ArmPlant()
        traces.append(run_loop(plant, _axes(plant), 0.7, events=events, compiled=compiled))
    fast, slow = traces
    both = (fast["t"] > 0.26) & (fast["t"] < 0.34)
    assert np.allclose(fast["push_n"][both], 8.0)  # both held: 5 N + 3 N
    assert fast.compiled_ticks == len(fast["t"])
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col


def test_compiled_ticks_stop_on_a_broken_invariant_as_the_python_ones():
    """Full valve on cylinder 1 without the θ13 stop carries the arm through its toggle: the
    compiled ticks stop the run with the same error (invariant, where, time) as Python's."""
    from pneuarm.invariants import InvariantViolation

    errors = []
    for compiled in (True, False):
        plant = ArmPlant()
        plant.model.jnt_limited[plant.model.joint("theta13").id] = 0
        axes = [AxisLoop(make_controller("open-loop"), Constant(u)) for u in (10.0, 5.25)]
        with pytest.raises(InvariantViolation) as err:
            run_loop(plant, axes, 2.0, x0=(math.radians(60.0), math.radians(-120.0)),
                     compiled=compiled)
        errors.append(err.value)
    assert errors[0].invariant == "assembly branch"
    assert str(errors[0]) == str(errors[1])
    assert errors[0].t_s == errors[1].t_s


@pytest.mark.parametrize("mode", ["position", "force"])
def test_shaker_runs_compiled_as_in_python(mode):
    """The testbed's shaker (a chirp through the stinger, engaged at 0.2 s and released at
    0.7 s, as the impedance and release experiments drive it) runs in the compiled ticks
    between those instants: the trace equals the all-Python loop's bit for bit, the stinger
    force included."""
    from pneuarm.references import Chirp

    amp = 2e-3 if mode == "position" else 20.0
    signal = Chirp(0.0254 if mode == "position" else 0.0, amp, 1.0, 20.0, 0.5, t0_s=0.2)
    traces = []
    for compiled in (True, False):
        shaker = Shaker(mode=mode, signal=signal, engage_s=0.2, release_s=0.7)
        traces.append(run_loop(Testbed(), [AxisLoop(make_controller("pid"), Constant(0.0254))],
                               0.9, events=[shaker], compiled=compiled))
    fast, slow = traces
    engaged = (fast["t"] > 0.21) & (fast["t"] < 0.69)
    assert np.abs(fast["f_interaction"][engaged]).max() > 1.0  # the stinger acts
    assert np.all(fast["f_interaction"][fast["t"] > 0.71] == 0.0)
    assert fast.compiled_ticks == len(fast["t"])
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col


def test_numba_cache_is_keyed_by_every_source_file(tmp_path):
    """A change in any pneuarm file (here the pneumatics, which the compiled ticks compile in
    from another module) moves numba's cache to a new folder: no stale machine code. The
    folder is numba's configuration, not the environment's (which import leaves alone)."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import pneuarm

    src = Path(pneuarm.__file__).parent
    show = ("import os; before = dict(os.environ); import pneuarm, numba; "
            "assert dict(os.environ) == before; print(numba.config.CACHE_DIR)")
    dirs = []
    for k, edit in enumerate((False, True)):
        root = tmp_path / f"copy{k}"
        shutil.copytree(src, root / "pneuarm", ignore=shutil.ignore_patterns("__pycache__"))
        if edit:
            with open(root / "pneuarm" / "pneumatics" / "cylinder.py", "a") as f:
                f.write("\n# an edit\n")
        out = subprocess.run([sys.executable, "-c", show],
                             env={**os.environ, "PYTHONPATH": str(root), "NUMBA_CACHE_DIR": str(tmp_path / "c")},
                             capture_output=True, text=True, check=True, cwd=root)
        dirs.append(Path(out.stdout.strip()))
    assert dirs[0].parent == dirs[1].parent == tmp_path / "c" / "pneuarm-numba"
    assert dirs[0] != dirs[1]
    # a subprocess of a process that imported pneuarm (the CLI, a sweep worker, a notebook
    # kernel) computes the same folder from the same sources, not one nested in it (a cold
    # cache each time); so does one whose NUMBA_CACHE_DIR names a keyed folder already (set
    # by an older pneuarm in its parent)
    child = (f"import pneuarm, subprocess, sys; print(subprocess.run([sys.executable, '-c', {show!r}], "
             "capture_output=True, text=True, check=True).stdout.strip())")
    for cache_dir in (tmp_path / "c", dirs[0]):
        out = subprocess.run([sys.executable, "-c", child],
                             env={**os.environ, "PYTHONPATH": str(tmp_path / "copy0"),
                                  "NUMBA_CACHE_DIR": str(cache_dir)},
                             capture_output=True, text=True, check=True, cwd=tmp_path / "copy0")
        assert Path(out.stdout.strip()) == dirs[0]
    # the cache works through the configuration: a compiled function lands in the folder
    kernel = ("import pneuarm, numba, pathlib\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1\n"
              "f(1)\nprint(numba.config.CACHE_DIR)")
    (tmp_path / "copy0" / "k.py").write_text(kernel)
    out = subprocess.run([sys.executable, "k.py"], env={**os.environ, "PYTHONPATH": str(tmp_path / "copy0"),
                                                        "NUMBA_CACHE_DIR": str(tmp_path / "c")},
                         capture_output=True, text=True, check=True, cwd=tmp_path / "copy0")
    assert list(Path(out.stdout.strip()).rglob("*.nbi")), "no index written in the keyed folder"


def test_the_runner_is_called_through_its_entry_point_while_the_records_stay():
    """Once the compiled ticks have run on a set of records, the next call with the same
    records goes to that compilation's entry point directly (numba's dispatcher would type
    them again, ~30 us a call: once per environment step); new records (the grown trace
    record) go through the dispatcher once more. (The traces: this file's bit-for-bit tests.)"""
    from pneuarm.env.scenario_env import ScenarioGymEnv
    from pneuarm.sim import compiled

    env = ScenarioGymEnv("pendulum-hold", sets=["duration_s=1.0"])
    env.reset(seed=0)
    paths = []
    for _ in range(30):
        before = env.loop._entry
        env.step(np.zeros(1))
        paths.append("same" if env.loop._entry is before else "new")
    runner, _, entry = env.loop._entry
    assert runner is compiled.run_ticks
    assert entry in [c.entry_point for c in compiled.run_ticks.overloads.values()]
    assert paths.count("same") >= 25, paths


def test_a_direct_call_follows_its_record_and_agrees_with_the_dispatcher():
    """``DirectCall`` (a plant's control state from Python): the entry point of the last
    call's types while the record is the same object, numba's dispatch again for a new record,
    of another type too; every call's result is the njit function's."""
    from typing import NamedTuple

    from numba import njit

    from pneuarm.dispatch import DirectCall

    class Gains(NamedTuple):
        k: np.ndarray

    class Offset(NamedTuple):
        k: np.ndarray
        c: float

    @njit
    def apply(x, rec, out):
        for i in range(len(x)):
            out[i] = rec.k[i] * x[i]
        return out.sum()

    call = DirectCall(apply, records=(1,))
    x, out = np.array([1.0, 2.0]), np.zeros(2)
    first = Gains(np.array([3.0, 4.0]))
    assert call(x, first, out) == 11.0 and call._entry is not None
    entry = call._entry
    assert call(np.array([2.0, 0.5]), first, out) == 8.0 and call._entry is entry
    other = Offset(np.array([-1.0, 1.0]), 2.0)  # another record type: dispatched, a new entry
    assert call(x, other, out) == 1.0 and call._entry is not entry
    assert out.tolist() == [-1.0, 2.0]
    assert call(x, first, out) == apply(x, first, np.zeros(2))


@pytest.mark.parametrize("where", ["angle", "chamber"])
def test_a_non_finite_state_stops_the_python_ticks_naming_plant_and_time(where):
    """The loop's head checks the state every controller stepping sees: a NaN position or an
    infinite chamber state ends the run with SimulationDiverged naming the plant and the time
    of the tick, before any controller steps on it."""
    from pneuarm.invariants import SimulationDiverged

    plant = Testbed()
    control_state = plant.control_state
    ctrl = make_controller("pid")
    seen = []
    step = ctrl.step

    def record(t, y, ref):
        seen.append(t)
        return step(t, y, ref)

    def poisoned():
        ctx = control_state()
        if plant.data.time > 0.055:
            if where == "angle":
                ctx.q[0] = math.nan
            else:
                plant.states[0, 3] = math.inf
        return ctx

    plant.control_state, ctrl.step = poisoned, record
    with pytest.raises(SimulationDiverged, match=r"non-finite state of testbed at t = 0\.0600 s"):
        run_loop(plant, [AxisLoop(ctrl, Constant(0.0254))], 0.2, compiled=False)
    assert max(seen) == pytest.approx(0.05)


@pytest.mark.parametrize(("name", "changes", "compiles"), [
    ("pid", {}, True), ("mpc-v1", {}, True), ("open-loop", {}, False),
    ("impedance", {}, True), ("impedance", {"estimator": "fd"}, False),
    ("lqt", {"reference_derivatives": "filtered"}, False), ("smc", {"estimator": "fd"}, False),
    ("smc", {}, True),
])
def test_a_controller_says_whether_it_offers_a_compiled_step(name, changes, compiles):
    """``Controller.compiles``: the benchmark controllers step compiled with the Kalman filter
    and the reference's own derivatives only; the loop waits for a compiled step only from
    those (an impedance controller with the difference estimator: no Python ticks waiting,
    ``test_position_pid_steps_in_the_compiled_ticks``)."""
    c = make_controller(name)
    c.params = c.params.replace(**changes)
    assert c.compiles() is compiles
