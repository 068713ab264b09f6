"""The randomised property suite (issue 12): no run may break a physical invariant or crash."""

from __future__ import annotations

import dataclasses

import pytest

from pneuarm.control.base import make_controller, registry
from pneuarm.study import properties as prop

N_DEFAULT = 60  # runs in `make test` (the first 60 of the 2000), with the option space's 140 below
N_SLOW = 2000


def _assert_clean(results: list[dict]) -> None:
    bad = prop.failures(results)
    print("\n" + prop.summary_table(results))
    assert not bad, "\n".join(bad)


def test_sub_ranges_inside_documented_ranges(monkeypatch):
    prop.check_spaces()
    # the check can fail: a sub-range below a field's documented lower bound
    bad = {**prop.SPACES["testbed"], "pid": {"kp_n_per_m": (-1.0, 10.0)}}
    monkeypatch.setitem(prop.SPACES, "testbed", bad)
    with pytest.raises(ValueError, match="kp_n_per_m"):
        prop.check_spaces()


def test_generator_covers_every_controller_plant_event_and_reference():
    cases = prop.generate(N_DEFAULT)
    assert [c.index for c in cases] == list(range(N_DEFAULT))
    # every registered controller runs on the testbed, and on the arm each with a force output
    # (but SMC, testbed-only): iterated from the registry, not a closed list
    for name, cls in registry().items():
        assert name in prop.CONTROLLERS["testbed"], name
        assert (name in prop.CONTROLLERS["arm"]) == (cls.output == "force" and name not in prop.TESTBED_ONLY), name
    combos = {(c.plant, c.controller) for c in cases}
    assert combos == {(p, c) for p, names in prop.CONTROLLERS.items() for c in names}
    for plant, kinds in prop.EVENT_KINDS.items():
        acted = {e["kind"] for c in cases if c.plant == plant for e in c.events}
        assert acted == set(kinds) - {"none"}, plant
        assert any(c.plant == plant and not c.events for c in cases)
        refs = {r["kind"] for c in cases if c.plant == plant and c.controller != "open-loop"
                for r in c.references}
        assert refs == set(prop.REFERENCE_KINDS), plant
    # the arm gets pushes and strikes on both links and bound changes on both joints
    arm_events = [e for c in cases if c.plant == "arm" for e in c.events]
    assert {e["link"] for e in arm_events if "link" in e} == {"link3", "link5"}
    assert {e["joint"] for e in arm_events if e["kind"] == "bound-change"} == {"theta13", "theta35"}


def test_generator_is_seeded_and_draws_valid_parameters():
    a, b = prop.generate(30, master_seed=7), prop.generate(30, master_seed=7)
    assert a == b
    assert prop.generate(10, master_seed=7) == a[:10]  # a case depends on (seed, index) only
    assert prop.generate(30, master_seed=8) != a
    for case in a:
        for params in case.params:
            make_controller(case.controller, params, hinge=case.plant == "arm")  # validated against the metadata
            for key, (p_lo, p_hi) in prop.SPACES[case.plant][case.controller].items():
                assert p_lo <= params[key] <= p_hi, (case.index, key)
        if case.controller != "open-loop":
            for ref, (lo, hi) in zip(case.references, prop.axis_ranges(case.plant)):
                r = prop.make_reference(ref)
                t = [k * 0.01 for k in range(int(case.duration_s * 100) + 1)]
                assert all(lo < v < hi for v in r(t)), (case.index, ref)
        for ev in case.events:  # every disturbance is over before the runaway window
            end = ev.get("release_s", ev.get("t_s", 0.0))
            if ev["kind"] == "push":
                end = ev["start_s"] + ev["duration_s"]
            elif ev["kind"] == "impact":
                end = ev["start_s"] + 2 * (ev["approach_m"] + ev["overtravel_m"]) / ev["speed_m_per_s"]
            assert end <= case.duration_s - prop.TAIL_S + 1e-9, (case.index, ev)


def test_same_case_same_numbers_on_a_reused_plant():
    """Plants are built once per process and reset by every run: results must not depend on
    what ran before (a testbed shaker run, then an arm strike, each run twice)."""
    cases = prop.generate(40)
    picked = [next(c for c in cases if c.plant == "testbed" and c.event_kind == "shaker-position"),
              next(c for c in cases if c.plant == "arm" and c.event_kind == "impact")]
    first = [prop.run_case(c) for c in picked]
    again = [prop.run_case(c) for c in reversed(picked)][::-1]
    for x, y in zip(first, again):
        x.pop("wall_s"), y.pop("wall_s")
        assert x == y
        assert x["outcome"] == "ok" and "tail_error_fraction" in x


def test_runaway_is_detected():
    """A run whose reference jumps beyond what the controller can follow within the tail is a
    runaway: the criterion can fire (a PID with 1 N of force on a 40 mm step)."""
    case = next(c for c in prop.generate(20) if c.plant == "testbed" and c.controller == "pid")
    case = dataclasses.replace(case, events=[], params=[{"force_limit_n": 1.0, "ki_n_per_m_s": 0.0}],
                               references=[{"kind": "steps", "levels_v": [0.005, 0.045], "period_s": 0.5}])
    res = prop.run_case(case)
    assert res["outcome"] == "ok" and res["runaway"], res


def test_randomised_runs_break_no_invariant_and_do_not_crash():
    results = prop.run_cases(prop.generate(N_DEFAULT, duration_s=1.0), workers=2)
    assert len(results) == N_DEFAULT
    _assert_clean(results)


@pytest.mark.slow
def test_randomised_2000_runs():
    results = prop.run_cases(prop.generate(N_SLOW, duration_s=1.0), workers=2, progress=True)
    assert len(results) == N_SLOW
    _assert_clean(results)


# -- the whole documented option space (issue 26: the suite above samples near the defaults) --
N_OPTION_DEFAULT = 140  # with the 60 runs above: 200 randomised runs in `make test`
N_OPTION_SLOW = 5000


def test_option_space_sampler_exercises_every_documented_option_value():
    """Without running anything: the first len(chunks) cases set every slot of every option at
    least once (each choice of a choices field, so each bool; three bins over each numeric
    range), the options are every key `pneuarm params` lists with a choice or a range and every
    parameter of the scenarios' controllers; gas modes, presets, solvers and timing among them;
    values lie in their bins; some arm cases give the joints different MPC horizons; the
    scenarios bring their events on the arm and the custom robots."""
    from pneuarm.scenarios import overrides as ov
    from pneuarm.study import option_space as osp

    table = osp.slot_table()
    cases = osp.generate(len(osp.chunks()))
    exercised = {s for c in cases for s in c.options}
    assert {f"{o.key}#{s}" for _, _, o, s in table} <= exercised
    keys = {o.key for _, _, o, _ in table}
    for plant in ("testbed", "arm"):
        listed = {o.key for o in osp.options_of(ov.plant_params(plant), "plant", ov.plant_keys(plant))}
        assert listed and listed <= keys, plant
        assert set(ov.plant_keys(plant)) - keys <= {k for k in ov.plant_keys(plant)
                                                    if not isinstance(ov.plant_keys(plant)[k].default, int | float | str)}
    for key in ("plant.actuator.gas.thermo", "plant.preset", "plant.timing.jitter_ticks", "sensors.velocity"):
        assert key in keys, key
    options = {o.key: o for _, _, o, _ in table}
    own = {(name, o.key): o for _, name, o, _ in table}  # a controller's bins are its scenario's
    assert {v for kind, v in options["plant.actuator.gas.thermo"].slots} == {"adiabatic", "isothermal"}
    solvers = [o for o in options.values() if o.key.endswith(".solver")]
    assert solvers and all(len(o.slots) > 1 for o in solvers)
    for c in cases:  # each drawn value lies in its slot
        values = dict(s.split("=", 1) for s in c.sets)
        for slot in c.options:
            key, s = slot.split("#")
            kind = own.get((c.scenario, key), own.get(("", key))).slots[int(s)]
            if kind[0] == "bin" and key in values:
                assert kind[1] - 1e-9 <= float(values[key]) <= kind[2] + 1e-9 or kind[4], (c.index, key)
    more = osp.generate(400)
    assert any(c.known == "per-joint-horizon" for c in more)
    for family in ("arm", "custom"):
        assert any(osp._spec(n).events for n in osp.SCENARIOS[family]), family


def _option_results(n: int) -> list[dict]:
    from pneuarm.study import option_space as osp

    return osp.run_cases(osp.generate(n), workers=2)


def test_option_space_runs_have_no_crash_false_alarm_or_nan_metric():
    """The first runs over the option space: no crash, no invariant alarm on a value within
    round-off of its bound, no NaN metric. Crashes of per-joint MPC horizons that differ are
    the known defect in the lead's compiled bookkeeping (option_space.KNOWN): counted apart."""
    from pneuarm.study import option_space as osp

    results = _option_results(N_OPTION_DEFAULT)
    print("\n" + osp.summary_markdown(results))
    assert len(results) == N_OPTION_DEFAULT
    bad = osp.failures(results)
    assert not bad, "\n".join(bad)


def test_per_joint_horizons_that_differ_run():
    """The issue's command: `pneuarm run --duration 1 --set joints.theta35.controller.horizon=20`
    crashed in the compiled bookkeeping (each axis's diagnostics rows are as wide as its own
    step now): both MPCs step compiled, each with its own horizon's plans."""
    from pneuarm.scenarios.run import simulate_scenario
    from pneuarm.scenarios.schema import load_scenario

    metrics, trace, _ = simulate_scenario(load_scenario("arm-track", ["duration_s=1.0",
                                                                      "joints.theta35.controller.horizon=20"]))
    assert trace.duration_s == pytest.approx(1.0)
    # every tick compiled but the MPCs' first two periods (the loop waits for their compiled steps)
    assert trace.compiled_ticks >= len(trace["t"]) - 20
    assert [len(trace.diagnostics[j][-1]["plan_u_n"]) for j in (0, 1)] == [15, 20]


@pytest.mark.slow
def test_option_space_5000_runs():
    """`pneuarm bench properties --runs 5000` in pytest form."""
    from pneuarm.study import option_space as osp

    results = _option_results(N_OPTION_SLOW)
    print("\n" + osp.summary_markdown(results))
    assert not osp.failures(results)
