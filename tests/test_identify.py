"""System identification (pneuarm.identify, issue 30): the log format and its checks, the replay
against the MuJoCo plant, the clamp, blind recovery of a hidden testbed through the command
line, and what is undetermined."""

import json
import math

import numpy as np
import pytest

from pneuarm.cli import main
from pneuarm.identify.fit import covariance, is_undetermined, uncertainty
from pneuarm.identify.logfile import (
    COLUMNS,
    Log,
    LogError,
    LogLimits,
    check_log,
    read_log,
    write_log,
)
from pneuarm.identify.program import ProgramParams, Valve, build_program
from pneuarm.identify.replay import initial_checkpoint, replay, replay_input
from pneuarm.identify.rig import run_program
from pneuarm.identify.target import LoadTable
from pneuarm.params import SensorParams, TestbedParams, apply_preset, read_toml
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.pneumatics.cylinder import actuator_const
from pneuarm.study.recovery import (
    CLOSED_LOOP,
    CLOSED_LOOP_TOLERANCE,
    TOLERANCE,
    closed_loop,
    hidden_keys,
    plant_table,
    truth_of,
)

# a hidden testbed away from every default (the recovery's ranges, HIDDEN in pneuarm/study/recovery.py)
HIDDEN = {"plant_area_max_m2": 4.2e-6, "dead_volume_cap_m3": 3.1e-6, "dead_volume_rod_m3": 6.3e-6,
          "tube_length_m": 0.52, "spool_cutoff_hz": 62.0, "supply_droop_pa_s_per_kg": 1.1e7,
          "f_static_n": 11.0, "f_coulomb_fraction": 0.7, "c_viscous_kg_per_s": 7.5,
          "v_stribeck_m_per_s": 0.06, "moving_mass_kg": 3.7}
LIMITS = LogLimits(0.0508, 0.0, 10.0, 101325.0, 2e-4)


def _plant(sensors: str) -> Testbed:
    table, sens = apply_preset("testbed", plant_table(HIDDEN), {})
    tp = TestbedParams().with_overrides(table, prefix="plant")
    return Testbed(tp, SensorParams().with_overrides(sens, prefix="sensors") if sensors == "hardware" else SensorParams())


def _program(plant: Testbed, **settings):
    v = plant.params.actuator.valve
    return build_program(ProgramParams(**settings), plant.params.actuator.cylinder.stroke_m,
                         Valve(v.u_offset_v, v.u_min_v, v.u_max_v))


@pytest.fixture(scope="module")
def ideal_log():
    """A short program on the hidden testbed with ideal sensors (the replay's exact reference)."""
    plant = _plant("ideal")
    prog = _program(plant, step_levels=3, run_count=3, holdout=False)
    return plant, run_program(plant, 0, prog, seed=1)


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """The full program on the hidden testbed with the hardware preset's sensors, identified
    blind through the command line (the preset as the known base, nothing of HIDDEN)."""
    d = tmp_path_factory.mktemp("identify")
    plant = _plant("hardware")
    log = run_program(plant, 0, _program(plant), seed=7)
    write_log(log, d / "log.parquet")
    write_log(log, d / "log.csv")
    code = main(["identify", str(d / "log.parquet"), "--out", str(d / "fit"), "--set", "plant.preset=hardware"])
    assert code == 0
    return plant, log, d


# -- the log and its checks -------------------------------------------------------------------
def _good(n: int = 1000) -> Log:
    t = np.arange(n) * 1e-3
    cols = {"t_s": t, "u_v": np.full(n, 5.25), "x_m": np.full(n, 0.02), "p_a_pa": np.full(n, 3.5e5),
            "p_b_pa": np.full(n, 3.7e5), "phase": np.array(["clamp/a"] * n)}
    return Log(cols, {}, "test.csv")


def _bad(change):
    log = _good()
    change(log.columns)
    return log


BAD_LOGS = [
    ("missing", lambda c: c.pop("p_b_pa"), "column 'p_b_pa' is missing"),
    ("misnamed", lambda c: c.__setitem__("p_a", c.pop("p_a_pa")), "'p_a' is not a log column (did you mean 'p_a_pa'?)"),
    ("bar", lambda c: c.__setitem__("p_a_pa", c["p_a_pa"] / 1e5), "column 'p_a_pa': values 3.5 to 3.5 look like bar"),
    ("kpa", lambda c: c.__setitem__("p_b_pa", c["p_b_pa"] / 1e3), "column 'p_b_pa'"),
    ("gauge", lambda c: c.__setitem__("p_a_pa", np.linspace(1.02e5, 6.5e5, 1000) - 101325.0), "gauge pressure"),
    ("nan", lambda c: c["p_a_pa"].__setitem__(17, math.nan), "column 'p_a_pa': 1 values are NaN or infinite, the first in row 18"),
    ("time", lambda c: c["t_s"].__setitem__(400, c["t_s"][398]), "column 't_s': time does not increase at row 401"),
    ("rate", lambda c: c.__setitem__("t_s", np.arange(1000) * 1.1e-3), "not a whole number of physics substeps"),
    ("jitter", lambda c: c["t_s"].__setitem__(500, c["t_s"][500] + 3e-4), "the identifier needs a constant rate"),
    ("mm", lambda c: c.__setitem__("x_m", c["x_m"] * 1e3), "column 'x_m': values 20 to 20 look like millimetres"),
    ("stroke", lambda c: c.__setitem__("x_m", c["x_m"] + 0.1), "leave the stroke"),
    ("volts", lambda c: c["u_v"].__setitem__(3, 24.0), "column 'u_v'"),
    ("kind", lambda c: c.__setitem__("phase", np.array(["clmp/a"] * 1000)), "column 'phase': row 1 has label 'clmp/a'"),
    ("moving clamp", lambda c: c.__setitem__("x_m", np.linspace(0.02, 0.025, 1000)), "the clamped piston moves by 5 mm"),
]


@pytest.mark.parametrize(("change", "message"), [b[1:] for b in BAD_LOGS], ids=[b[0] for b in BAD_LOGS])
def test_bad_logs_are_refused_naming_the_column(change, message):
    check_log(_good(), LIMITS)  # the base log is fine
    with pytest.raises(LogError, match=None) as err:
        check_log(_bad(change), LIMITS)
    assert message in str(err.value)


def test_a_short_log_is_refused():
    with pytest.raises(LogError, match="column 't_s': the log has 300 samples"):
        check_log(_good(300), LIMITS)


def test_csv_and_parquet_read_back_equal(identified):
    _, log, d = identified
    pq, csv = read_log(d / "log.parquet"), read_log(d / "log.csv")
    assert set(pq.columns) == set(csv.columns) == {c.name for c in COLUMNS}
    for name in ("t_s", "u_v", "x_m", "p_a_pa", "p_b_pa", "p_s_pa", "f_load_n"):
        np.testing.assert_allclose(csv[name], log[name], rtol=1e-8, atol=1e-9)
    assert list(csv["phase"]) == list(log["phase"])
    assert pq.metadata["holdout_from_s"] and pq.metadata["sensors.pressure_cutoff_hz"] == "160.0"


def test_cli_exits_2_on_bad_logs_and_an_unwritable_out(tmp_path, capsys, ideal_log):
    _, log = ideal_log
    bad = Log(dict(log.columns), {}, "x")
    bad.columns["p_a_pa"] = log["p_a_pa"] / 1e5
    write_log(bad, tmp_path / "bar.csv")
    assert main(["identify", str(tmp_path / "bar.csv"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "column 'p_a_pa'" in err and "bar" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    assert main(["identify", str(tmp_path / "none.csv"), "--out", "/proc/pneuarm-cannot-write"]) == 2
    assert "--out" in capsys.readouterr().err  # checked before the log is even read
    clamp_only = Log({k: v[:6000] for k, v in log.columns.items()}, {}, "clamp-only")
    write_log(clamp_only, tmp_path / "clamp.parquet")
    assert main(["identify", str(tmp_path / "clamp.parquet"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "column 'phase'" in err and "friction and mass need" in err


# -- the replay against the plant -------------------------------------------------------------
def test_replay_reproduces_the_mujoco_plant(ideal_log):
    """Two computations of the same program: the testbed (MuJoCo + kernel, clamped by its
    joint's range) and the replay (the compiled pneumatics at a clamped x, the kernel's
    implicit friction update), with the same parameters: micrometres and a few pascals apart
    (the one difference: MuJoCo's soft end stop against the replay's inelastic one, in the
    air cushion's bounce after a hard arrival)."""
    plant, log = ideal_log
    c = plant.const
    c = c._replace(tube_delay_s=round(c.tube_delay_s / 2e-4) * 2e-4)
    inp = replay_input(log, c.stroke, 2e-4, 0.0)
    out = np.zeros((inp.n, 4))
    replay(c, inp, LoadTable.constant(c.stroke, plant.params.moving_mass_kg), initial_checkpoint(c, inp, (0.0, 0.0)),
           inp.n, out)
    dx = (log["x_m"] - out[:, 0])[inp.fit_x]
    dp = np.abs(np.r_[(log["p_a_pa"] - out[:, 1])[inp.fit_p], (log["p_b_pa"] - out[:, 2])[inp.fit_p]])
    assert np.sqrt(np.mean(dx**2)) < 5e-6  # micrometres; at most 0.1 mm in an end cap's bounce
    assert np.max(np.abs(dx)) < 1e-4
    assert np.median(dp) < 5.0 and np.percentile(dp, 99) < 500.0  # the supply droop's substep chatter
    moved = np.sum(np.abs(np.diff(log["x_m"][inp.fit_x])))
    assert moved > 0.2  # the free phases travel (the comparison is not of a piston at rest)


def test_the_clamp_holds_and_its_load_cell_reads_the_pressure_force(ideal_log):
    plant, log = ideal_log
    c = plant.const
    for a, b, label in log.segments():
        if label.startswith("clamp/"):
            x = log["x_m"][a:b]
            # blocked under up to 300 N: MuJoCo's soft limit yields ~1.3 um at a valve step's onset
            # (0.05 % of a dead volume) and takes it back within 10 ms
            assert np.ptp(x) < 2e-6 and np.ptp(x[10:]) < 2e-7, label
            force = log["p_a_pa"][a:b] * c.area_a - log["p_b_pa"][a:b] * c.area_b - c.p_atm * (c.area_a - c.area_b)
            # at rest (after the soft limit's 10 ms yield above): eq. 9, but where the force crosses zero
            err = np.abs(log["f_load_n"][a:b] - force)[10:]
            assert np.median(err) < 0.05 and np.mean(err > 0.5) < 0.02, label
        else:
            assert np.all(log["f_load_n"][a:b] == 0.0)


def test_schedule_is_the_program(ideal_log, tmp_path):
    plant, log = ideal_log
    prog = _program(plant, step_levels=3, run_count=3, holdout=False)
    csv, js = prog.write_schedule(tmp_path)
    rows = np.genfromtxt(csv, delimiter=",", names=True, dtype=None, encoding=None)
    assert len(rows) == len(log)
    move = rows["kind"] == "move"
    assert np.all(np.isnan(rows["u_v"][move])) and not np.any(np.isnan(rows["u_v"][~move]))
    delay = int(log.metadata["output_delay_ticks"])  # the log holds the voltage as applied
    np.testing.assert_allclose(log["u_v"][delay:][~move[:-delay or None]], rows["u_v"][:-delay or None][~move[:-delay or None]],
                               atol=1e-5)
    doc = json.loads(js.read_text())
    assert [p["label"] for p in doc["phases"]] == [p.label for p in prog.phases]


# -- identification: blind recovery, the files, undetermined parameters ----------------------
def test_identification_recovers_the_hidden_testbed(identified):
    plant, _, d = identified
    report = json.loads((d / "fit" / "report.json").read_text())
    truth = truth_of(plant.params)
    params = report["parameters"]
    for name, tol in TOLERANCE.items():
        assert params[name]["determined"], name
        err = params[name]["value"] - truth[name] if name == "delay" else params[name]["value"] / truth[name] - 1
        assert abs(err) <= tol, (name, params[name]["value"], truth[name])
    assert abs(params["mass"]["value"] / truth["mass"] - 1) < 0.05
    names, corr = report["correlation"]["names"], np.array(report["correlation"]["matrix"])
    assert corr.shape == (len(names), len(names)) and np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T)
    for ch in ("p_a", "p_b", "x"):
        assert 0.0 < report["validation_error"][ch] < (2e-3 if ch != "x" else 1e-3) * (1e6 if ch != "x" else 1)
    assert all((d / "fit" / f).stat().st_size > 10_000 for f in ("fit_signals.png", "fit_steps.png", "flow_area_map.png"))
    assert all(abs(e["factor"] - 1.0) < 0.1 for e in report["flow_area_map"])  # eq. 11's shape holds


def test_params_toml_loads_as_plant_keys(identified):
    from pneuarm.scenarios.schema import load_scenario

    plant, _, d = identified
    doc = read_toml(d / "fit" / "params.toml", "params.toml")
    tp = TestbedParams().with_overrides({"preset": "hardware", **doc["plant"]}, prefix="plant")
    c, truth = actuator_const(tp.actuator), truth_of(plant.params)
    assert c.v_dead_a == pytest.approx(truth["v_dead_a"], rel=0.1) and c.v_dead_b == pytest.approx(truth["v_dead_b"], rel=0.1)
    assert abs(round(c.tube_delay_s / 2e-4) - truth["delay"]) <= 1
    sets = json.loads((d / "fit" / "report.json").read_text())["set_args"]
    spec = load_scenario("testbed-sine", ["plant.preset=hardware", *sets])  # every key accepted
    assert spec.plant_params.actuator.valve.plant_area_max_m2 == pytest.approx(tp.actuator.valve.plant_area_max_m2, rel=1e-5)


def test_groups_not_requested_are_not_written(identified, tmp_path):
    _, log, d = identified
    end = max(b for _, b, label in log.segments() if label.startswith("clamp/") and b < len(log) // 2)
    clamp = Log({k: v[:end] for k, v in log.columns.items()}, dict(log.metadata), "clamp part")
    clamp.metadata["holdout_from_s"] = "1e9"
    write_log(clamp, tmp_path / "clamp.parquet")
    assert main(["identify", str(tmp_path / "clamp.parquet"), "--out", str(tmp_path / "v"), "--params", "valve,volumes",
                 "--set", "plant.preset=hardware"]) == 0
    doc = read_toml(tmp_path / "v" / "params.toml", "params.toml")
    assert "friction" not in doc["plant"]["actuator"] and "moving_mass_kg" not in doc["plant"]
    report = json.loads((tmp_path / "v" / "report.json").read_text())
    assert report["undetermined"]["f_static"].startswith("not fitted")


def test_a_flat_direction_is_undetermined():
    """Two parameters that move the residuals identically: each alone has an infinite variance."""
    rng = np.random.default_rng(0)
    col = rng.standard_normal(200)
    jac = np.column_stack([col, col, rng.standard_normal(200)])
    r = 0.1 * rng.standard_normal(200)
    cov = covariance(jac, r, np.arange(200) // 10)
    unc = uncertainty(["f_static", "f_coulomb", "c_viscous"], {"f_static": 5.0, "f_coulomb": 5.0, "c_viscous": 5.0}, cov)
    assert is_undetermined("f_static", *unc["f_static"]) and is_undetermined("f_coulomb", *unc["f_coulomb"])
    assert not is_undetermined("c_viscous", *unc["c_viscous"])


def test_the_experiment_writes_log_and_schedule(tmp_path, capsys):
    short = ["--set", "experiment.step_levels=2", "--set", "experiment.run_count=2", "--set", "experiment.holdout=false"]
    assert main(["experiment", "identification", *short, "--out", str(tmp_path)]) == 0
    for f in ("metrics.json", "log.parquet", "schedule.csv", "schedule.json"):
        assert (tmp_path / f).exists(), f
    metrics = json.loads((tmp_path / "metrics.json").read_text())["metrics"]
    assert metrics["clamp_s"] > 0 and metrics["free_s"] > 0 and metrics["log_samples"] == len(read_log(tmp_path / "log.parquet"))
    assert main(["experiment", "identification", "--controller", "pid", "--out", str(tmp_path / "x")]) == 2
    assert "--controller open-loop" in capsys.readouterr().err


def test_the_identified_plant_reproduces_the_closed_loop(identified):
    """Issue 30: the plant of the identified params.toml gives the hidden plant's 1 Hz sine
    RMSE under PID and the impedance experiment's stiffness within 10 % (MPC v1 and every
    recovery set: ``python -m pneuarm.study.recovery --closed-loop``, tests/test_identify_recovery.py);
    the hardware preset's own values miss the sine's RMSE by more (the comparison can fail)."""
    _, _, d = identified
    keys = {k: float(v) for k, v in (a.split("=", 1) for a in json.loads((d / "fit" / "report.json").read_text())["set_args"])}
    sine_pid, impedance_pid = CLOSED_LOOP[0], CLOSED_LOOP[2]
    rows = closed_loop(hidden_keys(HIDDEN), keys, runs=(sine_pid, impedance_pid))
    for r in rows:
        assert abs(r["relative_difference"]) <= CLOSED_LOOP_TOLERANCE, r
    preset = closed_loop(hidden_keys(HIDDEN), {}, runs=(sine_pid,))[0]
    assert abs(preset["relative_difference"]) > CLOSED_LOOP_TOLERANCE, preset
