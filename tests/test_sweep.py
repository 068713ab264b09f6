"""Sweep machinery: expansion, failure recording, resume after a kill, Dask path, plots."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pneuarm.experiments.operating_points import OPERATING_POINTS
from pneuarm.labels import label
from pneuarm.study.plots import combination_points, hull_polygon, plot
from pneuarm.study.sweep import run_sweep
from pneuarm.study.sweep_spec import load_sweep, parse_sweep
from pneuarm.study.sweep_store import PARTS_DIR, read_results

SYN = "pneuarm.study.synthetic:run"


def write_sweep(tmp_path, kp, kd, n_steps=2000, ops=(0, 1), name="toy"):
    text = textwrap.dedent(f"""
        name = "{name}"
        seed = 3
        experiments = ["{SYN}"]
        operating_points = {list(ops)}
        [experiment."{SYN}"]
        n_steps = {n_steps}
        [[controllers]]
        name = "pd"
        dominant = "kp"
        [controllers.grid]
        kp = {list(kp)}
        kd = {list(kd)}
    """)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def comparable(table):
    rows = sorted(table.to_pylist(), key=lambda r: r["run_id"])
    for r in rows:
        r.pop("wall_time_s")
    return rows


def test_expansion_is_the_cartesian_product_with_stable_ids(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, [1.0, 2.0, 3.0], [0.5, 1.0], ops=(0, 3, 9)))
    assert len(sweep.runs) == 3 * 2 * 3
    assert len({r.run_id for r in sweep.runs}) == 18
    again = load_sweep(write_sweep(tmp_path, [1.0, 2.0, 3.0], [0.5, 1.0], ops=(0, 3, 9)))
    assert [r.run_id for r in again.runs] == [r.run_id for r in sweep.runs]
    assert [r.seed for r in again.runs] == [r.seed for r in sweep.runs]
    doc = dict(experiments=["sine", "impedance"], operating_points="all",
               controllers=[dict(name="pid", grid=dict(kp_n_per_m=[1e3, 2e3]))])
    s = parse_sweep(doc)
    assert len(s.runs) == 2 * 2 * 10
    # the two experiments of one configuration share its config_id (joins metrics for plots)
    by_config = {}
    for r in s.runs:
        by_config.setdefault(r.config_id, set()).add(r.experiment)
    assert all(v == {"sine", "impedance"} for v in by_config.values())
    with pytest.raises(ValueError, match="unknown sweep keys"):
        parse_sweep(dict(doc, experimnts=["x"]))
    with pytest.raises(ValueError, match="operating point"):
        parse_sweep(dict(doc, operating_points=[12]))


def test_failures_are_recorded_and_the_rest_complete(tmp_path):
    # kp < 0 raises; kd = -1000 diverges to NaN; the other configurations are fine
    path = write_sweep(tmp_path, [100.0, -1.0, 1000.0], [10.0, -1000.0], n_steps=20_000)
    summary = run_sweep(path, workers=0, out_dir=tmp_path / "out", progress=False)
    rows = pq.read_table(summary.results_path).to_pylist()
    assert len(rows) == summary.total == 12
    for r in rows:
        params = json.loads(r["params"])
        if params["kp"] < 0:
            assert r["status"] == "failed" and "controller.kp = -1.0" in r["error"]
        elif params["kd"] < 0:
            assert r["status"] == "failed" and "non-finite" in r["error"]
        else:
            assert r["status"] == "ok" and r["error"] is None and np.isfinite(r["rmse_mm"])
            assert r["version"] and r["wall_time_s"] > 0 and r["param.kp"] == params["kp"]
    assert summary.failed == 8
    # stiffer PD, smaller error: the synthetic experiment is physics, not a stub
    ok = {(json.loads(r["params"])["kp"], r["operating_point"]): r["rmse_mm"] for r in rows
          if r["status"] == "ok"}
    assert ok[(1000.0, 1)] < ok[(100.0, 1)]


def test_resume_after_kill_does_not_repeat_recorded_runs(tmp_path):
    path = write_sweep(tmp_path, [float(k) for k in range(100, 2100, 100)], [10.0],
                       n_steps=60_000, ops=(0,))
    out = tmp_path / "out"
    code = ("from pneuarm.study.sweep import run_sweep; import sys; "
            "run_sweep(sys.argv[1], workers=0, out_dir=sys.argv[2], progress=False, flush_s=0)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path), str(out)])
    parts = out / PARTS_DIR
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.exists() and len(list(parts.glob("part-*.parquet"))) >= 4:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {r["run_id"]: r["wall_time_s"] for r in read_results(out).to_pylist()}
    assert 4 <= len(before) < 20, "the kill must land mid-sweep"
    assert not (out / "results.parquet").exists()
    summary = run_sweep(path, workers=0, out_dir=out, progress=False)
    assert summary.skipped == len(before) and summary.ran == 20 - len(before)
    rows = pq.read_table(summary.results_path).to_pylist()
    assert len(rows) == 20 and len({r["run_id"] for r in rows}) == 20
    after = {r["run_id"]: r["wall_time_s"] for r in rows}
    assert all(after[k] == v for k, v in before.items())  # recorded rows were not re-run
    assert not list(parts.glob("*.parquet"))  # consolidated
    # a third call has nothing to do
    assert run_sweep(path, workers=0, out_dir=out, progress=False).ran == 0


def test_local_cluster_matches_process_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    path = write_sweep(tmp_path, [100.0, 1000.0, -1.0], [10.0, 30.0], n_steps=3000)
    local = run_sweep(path, workers=2, out_dir=tmp_path / "local", progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = run_sweep(path, scheduler=cluster.scheduler_address, out_dir=tmp_path / "dask",
                         progress=False)
    a = comparable(pq.read_table(local.results_path))
    b = comparable(pq.read_table(dask.results_path))
    assert len(a) == 12 and a == b


def test_combination_plot_filters_and_hulls(tmp_path):
    rows = []
    for i, (ctrl, k, nrmsve) in enumerate([("a", 1.0, 1.0), ("a", 2.0, 2.0), ("a", 3.0, 1.0),
                                           ("a", 4.0, 99.0), ("b", 1.0, 1.0), ("b", 5.0, 3.0)]):
        cid = f"c{i}"
        base = dict(config_id=cid, controller=ctrl, dominant_value=k, status="ok")
        rows.append(dict(base, experiment="sine", rmse_mm=10.0 / k, nrmsve=nrmsve))
        rows.append(dict(base, experiment="impedance", stiffness_n_per_m=1000.0 * k + (k == 2) * 900))
    rows.append(dict(config_id="c9", controller="b", dominant_value=9.0, status="failed",
                     experiment="sine", rmse_mm=None, nrmsve=None))
    groups = combination_points(rows, "rmse_mm", "stiffness_n_per_m")
    assert sorted(groups) == ["a", "b"]
    assert len(groups["a"]["x"]) == 3  # nRMSvE 99 dropped
    np.testing.assert_allclose(sorted(groups["a"]["y"]), [1000.0, 2900.0, 3000.0])
    assert hull_polygon(groups["a"]["x"], groups["a"]["y"]).shape == (3, 2)
    assert hull_polygon(groups["b"]["x"], groups["b"]["y"]) is None  # two points: no hull
    assert len(combination_points(rows, "rmse_mm", "stiffness_n_per_m", None)["a"]["x"]) == 4
    with pytest.raises(ValueError, match="bandwidth_hz"):
        combination_points(rows, "rmse_mm", "bandwidth_hz")
    import pyarrow as pa

    names = sorted(set().union(*rows))
    table = pa.Table.from_pylist([{k: r.get(k) for k in names} for r in rows])
    pq.write_table(table, tmp_path / "r.parquet")
    png = plot(tmp_path / "r.parquet", "rmse_mm", "stiffness_n_per_m", tmp_path / "p.png")
    assert png.stat().st_size > 5000 and png.read_bytes()[:4] == b"\x89PNG"
    import matplotlib

    with matplotlib.rc_context({"svg.fonttype": "none"}):  # text as text: the labels readable
        svg = plot(tmp_path / "r.parquet", "rmse_mm", "stiffness_n_per_m", tmp_path / "p.svg").read_text()
    # the labels of the metric table (pneuarm.labels.METRICS), never the raw column names
    assert label("rmse_mm") in svg and label("stiffness_n_per_m") in svg
    assert "rmse_mm" not in svg and "stiffness_n_per_m" not in svg


def test_labels_name_the_quantity_and_unit():
    from pneuarm.labels import METRICS, label, number

    for name, (what, unit) in METRICS.items():  # a metric: its description and unit
        assert label(name) == f"{what} ({unit})"
    assert label("bandwidth_hz") == "position bandwidth (±3 dB) (Hz)"
    assert label("some_new_metric_s") == "some new metric (s)"
    assert number(0.026987499999999998) == "0.0269875" and number(1000.0) == "1000.0"
    assert number(1.8e-06) == "1.8e-06" and float(number(5e-05)) == 5e-05


def test_sweep_examples_parse():
    root = os.path.join(os.path.dirname(__file__), "..", "sweeps")
    files = [f for f in os.listdir(root) if f.endswith(".toml")]
    assert files
    for f in files:
        assert load_sweep(os.path.join(root, f)).runs


SAME = """
# the same sweep as toy.toml, written otherwise: a comment, other key and value orders,
# operating points by name, the grid's values reversed, kd fixed instead of a one-value grid
[experiment."{syn}"]
n_steps = 2000
[[controllers]]
dominant = "kp"
name = "pd"
[controllers.fixed]
kd = 0.5
[controllers.grid]
kp = [2.0, 1.0]
"""


def test_the_same_sweep_is_the_same_runs_under_the_same_name(tmp_path):
    """The identity (docs: sweep_spec): name + hash of the runs, not of the file's text."""
    base = load_sweep(write_sweep(tmp_path, [1.0, 2.0], [0.5], ops=(0, 3)))
    names = ", ".join(f'"{OPERATING_POINTS[i].name}"' for i in (3, 0))
    text = (f'seed = 3\noperating_points = [{names}]\nexperiments = ["{SYN}"]\nname = "toy"\n'
            + SAME.format(syn=SYN))
    (tmp_path / "same.toml").write_text(text)
    same = load_sweep(tmp_path / "same.toml")
    assert same.source != base.source and same.spec_sha256 == base.spec_sha256
    # what changes a row changes the identity
    for changed in (write_sweep(tmp_path, [1.0, 2.0], [0.5], ops=(0, 3), name="toy2"),
                    write_sweep(tmp_path, [1.0, 2.0, 3.0], [0.5], ops=(0, 3)),
                    write_sweep(tmp_path, [1.0, 2.0], [0.5], ops=(0,)),
                    write_sweep(tmp_path, [1.0, 2.0], [0.5], n_steps=2001, ops=(0, 3))):
        assert load_sweep(changed).spec_sha256 != base.spec_sha256, changed.read_text()
    reseeded = tmp_path / "reseeded.toml"
    reseeded.write_text(text.replace("seed = 3", "seed = 4"))
    assert load_sweep(reseeded).spec_sha256 != base.spec_sha256
    all_ops = parse_sweep(dict(experiments=[SYN], operating_points="all",
                               controllers=[dict(name="pd", grid=dict(kp=[1.0]))]))
    listed = parse_sweep(dict(experiments=[SYN], operating_points=list(range(10)),
                              controllers=[dict(name="pd", grid=dict(kp=[1.0]))]))
    assert all_ops.spec_sha256 == listed.spec_sha256
    # so the folder takes the other spelling, and another executor, as the same sweep
    out = tmp_path / "out"
    assert run_sweep(base, workers=0, out_dir=out, progress=False).ran == 4
    again = run_sweep(tmp_path / "same.toml", workers=2, out_dir=out, progress=False,
                      retry_failed=True, flush_s=0.0)
    assert (again.skipped, again.ran) == (4, 0)


def test_plot_names_a_controller_or_operating_point_no_row_has(tmp_path, capsys):
    from pneuarm.cli import main

    rows = [dict(run_id=f"r{i}", config_id=f"c{i}", controller=c, status="ok", operating_point=op,
                 experiment="sine", rmse_mm=1.0 + i, nrmsve=1.0, stiffness_n_per_m=1e3 * (i + 1),
                 dominant_value=float(i))
            for i, (c, op) in enumerate([("pid", 0), ("pid", 1), ("mpc-v1", 0), ("mpc-v1", 3)])]
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "r.parquet")
    args = ["plot", str(tmp_path / "r.parquet"), "--x", "rmse_mm", "--y", "stiffness_n_per_m",
            "--out", str(tmp_path / "p.png")]
    for extra, expect in ((["--controllers", "nosuch"], "no rows match controller 'nosuch'; the "
                                                        "results have controllers: mpc-v1, pid"),
                          (["--controllers", "pid,mpc-v2"], "controller 'mpc-v2'"),
                          (["--controllers", "pid", "--operating-points", "0,7"],
                           "no rows match operating point 7; the results have operating points: 0, 1, 3")):
        assert main(args + extra) == 2
        err = capsys.readouterr().err
        assert expect in err and "known: []" not in err, err
    assert not (tmp_path / "p.png").exists()
    assert main(args + ["--controllers", "mpc-v1", "--operating-points", "3"]) == 0


def test_plot_examples_read_the_folder_their_sweep_writes():
    """`pneuarm plot --help` and the sweep files' comments point to the folder `pneuarm
    sweep` writes: ``--out DIR`` if their sweep command gives one, else runs/sweep-<file>."""
    import re

    from pneuarm.cli import build_parser

    root = Path(__file__).resolve().parent.parent
    sub = next(a for a in build_parser()._actions if a.dest == "cmd")
    helps = {"pneuarm plot --help": sub.choices["plot"].epilog}
    helps.update({str(p): p.read_text() for p in (root / "sweeps").glob("*.toml")})
    checked = 0
    for where, text in helps.items():
        outs = dict(re.findall(r"pneuarm sweep sweeps/(\w+)\.toml[^\n]*?--out (\S+)", text))
        for folder in re.findall(r"pneuarm plot (\S+)/results\.parquet", text):
            stem = folder.removeprefix("runs/sweep-")
            expected = outs.get(stem, f"runs/sweep-{stem}") if stem != folder else None
            if expected is None:  # a folder named by --out in the same text
                assert folder in outs.values(), (where, folder)
            else:
                assert (root / "sweeps" / f"{stem}.toml").exists() and folder == expected, (where, folder)
            checked += 1
    assert checked >= 4
