"""The pneuarm command line: outputs, and exit code 2 with one clear line on bad input."""

import json

import pytest

from pneuarm.cli import main
from pneuarm.sim.record import rrd_entity_rows


def test_run_writes_metrics_and_recording(tmp_path, capsys):
    assert main(["run", "--scenario", "testbed-sine", "--duration", "2", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    timings = json.loads((tmp_path / "timings.json").read_text())
    for key in ("scenario", "duration_s", "rmse_mm"):
        assert key in metrics
    assert timings["wall_s"] > 0 and timings["real_time_factor"] == pytest.approx(2.0 / timings["wall_s"])
    assert metrics["duration_s"] == pytest.approx(2.0)
    rows = rrd_entity_rows(tmp_path / "recording.rrd")
    assert rows["/pistons/position_mm"] >= 2000  # 1 kHz for 2 s
    assert "/pressures/chambers_bar" in rows and "/world/bodies/cart" in rows
    assert "rmse_mm" in capsys.readouterr().out


def test_trace_parquet_holds_every_signal(tmp_path):
    import pyarrow.parquet as pq

    assert main(["run", "--scenario", "testbed-sine", "--duration", "1", "--no-record", "--trace",
                 "--out", str(tmp_path)]) == 0
    table = pq.read_table(tmp_path / "trace.parquet")
    assert table.num_rows == 1000 and {"t", "x", "x_ref", "x_p_a", "x_p_b", "x_u", "f_interaction"} <= set(table.column_names)
    assert table.schema.metadata[b"scenario"] == b"testbed-sine"
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    x = table.column("x").to_numpy()[500:]
    r = table.column("x_ref").to_numpy()[500:]
    assert 1e3 * float(((x - r) ** 2).mean() ** 0.5) == pytest.approx(metrics["rmse_mm"], rel=1e-9)


def test_set_overrides_reach_the_controller(tmp_path):
    base = ["run", "--scenario", "testbed-sine", "--duration", "2", "--no-record", "--out", str(tmp_path)]
    assert main([*base, "--set", "controller.kp_n_per_m=1500", "--set", "reference.amplitude_m=0.01"]) == 0
    soft = json.loads((tmp_path / "metrics.json").read_text())
    assert main([*base, "--set", "reference.amplitude_m=0.01"]) == 0
    stiff = json.loads((tmp_path / "metrics.json").read_text())
    assert soft["rmse_mm"] > stiff["rmse_mm"]  # a softer PID tracks worse
    assert not (tmp_path / "recording.rrd").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["run", "--scenario", "testbed-sine", "--set", "controller.zz=1"], "'controller.zz' is not a key"),
        (["run", "--scenario", "testbed-sine", "--set", "controller.kp_n_per_m=-5"], "controller.kp_n_per_m = -5.0"),
        (["run", "--scenario", "testbed-sine", "--set", "plant.actuator.cylinder.bore_m=0"], "plant.actuator.cylinder.bore_m"),
        (["run", "--set", "joints.theta99.controller.k_max_nm_per_rad=3"], "'joints.theta99.controller.k_max_nm_per_rad'"),
        (["run", "--set", "joints.theta13.controller.k_max_nm_per_rad=-3"], "joints.theta13.controller.k_max_nm_per_rad = -3.0"),
        (["run", "--set", "plant.arm.l_ab_m=-1"], "plant.arm.l_ab_m"),
        (["run", "--set", "joints.theta13.controller=nope"], "joints.theta13.controller.name = 'nope'"),
        (["run", "--set", "duration_s=-1"], "duration_s = -1"),
        (["run", "--set", "bogus"], "expected key=value"),
        (["run", "--out", "/proc/pneuarm-cannot-write"], "cannot create directory"),
    ],
)
def test_bad_input_exits_2_with_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_listings(capsys):
    assert main(["scenarios"]) == 0
    assert "testbed-sine" in capsys.readouterr().out
    assert main(["controllers"]) == 0
    out = capsys.readouterr().out
    assert "controller.kp_n_per_m = 6000.0 [N/m]" in out
    assert main(["controllers", "pid", "--plant", "arm"]) == 0
    out = capsys.readouterr().out
    assert "joints.theta13.controller.kp_nm_per_rad = 6000.0 [N m/rad]" in out
    assert main(["params", "--assumed"]) == 0
    out = capsys.readouterr().out
    assert "bore_m" in out and "assumed" in out


def test_experiment_command(tmp_path, capsys):
    assert main(["experiment", "sine", "--controller", "pid", "--operating-point", "0",
                 "--set", "experiment.duration_s=2", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "metrics.json").read_text())
    assert result["operating_point"] == 0 and result["experiment"] == "sine"
    assert result["metrics"]["rmse_mm"] > 0 and result["metrics"]["valid"] is True
    assert main(["experiment", "sine", "--controller", "nope", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    assert "controller = 'nope': unknown controller" in capsys.readouterr().err


def test_switching_a_joint_controller_keeps_only_its_parameters():
    from pneuarm.scenarios.schema import load_scenario

    spec = load_scenario("arm-track", ["joints.theta13.controller=pid",
                                       "joints.theta13.controller.kp_nm_per_rad=40"])
    ax = spec.axes["theta13"]
    assert ax.controller == "pid" and ax.controller_params.kp_n_per_m == 40.0
    assert ax.controller_params.ki_n_per_m_s == type(ax.controller_params)().ki_n_per_m_s
    v2 = load_scenario("arm-track", ["joints.theta35.controller=mpc-v2"])
    assert v2.axes["theta35"].controller_params.k_max_n_per_m == 1000.0  # shared by v1 and v2


def test_sweep_ends_with_a_readable_line(tmp_path, capsys):
    (tmp_path / "sw.toml").write_text('name = "t"\nseed = 0\nexperiments = ["sine"]\n'
                                      'operating_points = [0]\n[experiment.sine]\nduration_s = 1.0\n'
                                      '[[controllers]]\nname = "pid"\n[controllers.grid]\n'
                                      'kp_n_per_m = [3000.0, 6000.0]\n')
    argv = ["sweep", str(tmp_path / "sw.toml"), "--out", str(tmp_path / "out"), "--workers", "0"]
    assert main(argv) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("t: ran 2 of 2 runs in ") and "(0 already recorded, 0 failed)" in last
    assert last.endswith(str(tmp_path / "out" / "results.parquet")) and "SweepSummary" not in last
    assert main(argv) == 0  # again: everything is recorded
    assert "t: ran 0 of 2 runs" in capsys.readouterr().out


def test_params_fit_100_columns_with_rounded_floats(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    assert main(["params"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 100
    assert "plant.arm.cylinder1.bore_m = 0.0269875 m" in lines  # not 0.026987499999999998
    import re

    for line in lines:
        if " = " in line and not line.startswith(" "):
            value = line.split(" = ", 1)[1].split(" ")[0]
            if not re.fullmatch(r"-?[0-9.]+(e[-+]?[0-9]+)?", value):
                continue  # strings, booleans, lists
            digits = re.sub(r"e.*$", "", value).replace(".", "").replace("-", "").lstrip("0")
            assert len(digits) <= 7, line  # at most 6 significant digits (+ a trailing 0)


def test_run_prints_a_rerun_command_that_exists(tmp_path, capsys, monkeypatch):
    """Where ``rerun`` is not on the PATH (only in .venv/bin), the printed command is its path."""
    import os
    import re
    import sys
    from pathlib import Path

    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    assert main(["run", "--scenario", "testbed-sine", "--duration", "0.2", "--out", str(tmp_path)]) == 0
    command = re.search(r"open with: (\S+) ", capsys.readouterr().out).group(1)
    assert Path(command).resolve() == (Path(sys.executable).parent / "rerun").resolve()
    assert os.access(command, os.X_OK)
