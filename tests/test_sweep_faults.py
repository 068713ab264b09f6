"""Sweep faults: killed workers, a killed parent, Ctrl-C, two sweeps on one folder, Dask.

The experiment is ``tests/faulty_experiment.py``: the synthetic PD loop that records each
attempt as a file and, on request, raises or SIGKILLs its own worker process.
"""

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from faulty_experiment import attempts

from pneuarm.cli import main
from pneuarm.study import synthetic
from pneuarm.study.sweep import (
    PARTS_DIR,
    ResultStore,
    SweepBusyError,
    load_sweep,
    read_results,
    run_sweep,
)

EXP = "faulty_experiment:run"
HERE = Path(__file__).resolve().parent
MARKER = "PNEUARM_SWEEP_TEST_MARKER"
linux_only = pytest.mark.skipif(not Path("/proc/self/environ").exists(),
                                reason="finds processes through /proc")


def write_sweep(tmp_path, faults, sleep_s=0.0, name="faults"):
    """One sweep, one [[controllers]] entry per fault kind with its kp values as the grid."""
    log = tmp_path / "log"
    log.mkdir(exist_ok=True)
    text = textwrap.dedent(f"""
        name = "{name}"
        seed = 5
        experiments = ["{EXP}"]
        operating_points = [1]
        [experiment."{EXP}"]
        n_steps = 2000
        sleep_s = {sleep_s}
        log_dir = "{log}"
    """)
    for fault, kps in faults:
        text += textwrap.dedent(f"""
            [[controllers]]
            name = "pd_{fault}"
            dominant = "kp"
            [controllers.grid]
            kp = {list(kps)}
            [controllers.fixed]
            fault = "{fault}"
            kd = 10.0
        """)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path, log


def fault_of(row):
    return json.loads(row["params"])["fault"]


def expected_rmse_mm(row):
    """The synthetic experiment computed here, in this process, for the row's run."""
    params = json.loads(row["params"])
    overrides = {"controller.kp": params["kp"], "controller.kd": params["kd"],
                 "experiment.n_steps": 2000}
    return synthetic.run(row["controller"], overrides, row["operating_point"], row["seed"])["rmse_mm"]


def env_with_marker(marker):
    """The environment of a sweep subprocess: a marker its workers inherit, the test modules."""
    path = [str(HERE), str(HERE.parent), os.environ.get("PYTHONPATH", "")]
    return dict(os.environ, **{MARKER: marker, "PYTHONPATH": os.pathsep.join(path)})


def marked_processes(marker):
    """pid -> command line of every live (not zombie) process whose environment has the marker."""
    found = {}
    needle = f"{MARKER}={marker}".encode()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if needle not in (d / "environ").read_bytes().split(b"\0"):
                continue
            if (d / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue
            found[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return found


def wait_for(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def start_sweep_process(path, out, marker, workers=2, flush_s=0.0, **popen):
    code = ("import sys; from pneuarm.study.sweep import run_sweep; "
            f"run_sweep(sys.argv[1], workers={workers}, out_dir=sys.argv[2], progress=False, "
            f"flush_s={flush_s})")
    return subprocess.Popen([sys.executable, "-c", code, str(path), str(out)],
                            env=env_with_marker(marker), stderr=subprocess.PIPE, text=True,
                            **popen)


def test_dead_workers_runs_are_retried_and_raising_runs_are_not(tmp_path):
    # the faults first, so the replacement workers start while the other worker runs the rest
    path, log = write_sweep(tmp_path, [("die_always", [700.0]), ("die_once", [300.0]),
                                       ("raise", [800.0]),
                                       ("none", [250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0,
                                                 16000.0, 32000.0, 64000.0])], sleep_s=0.05)
    s = run_sweep(path, workers=2, out_dir=tmp_path / "out", progress=False, max_worker_deaths=2)
    rows = pq.read_table(s.results_path).to_pylist()
    assert (s.total, s.ran, len(rows)) == (12, 12, 12)
    tries = attempts(log)
    for r in rows:
        fault = fault_of(r)
        n = len(tries[r["seed"]])
        if fault in ("none", "die_once"):
            assert r["status"] == "ok" and r["rmse_mm"] == expected_rmse_mm(r)
            # only the dead worker's run is repeated, never a run beside it
            assert n == (2 if fault == "die_once" else 1)
        elif fault == "die_always":
            assert r["status"] == "failed" and n == 2
            assert r["error"] == "worker died 2 times running it (last: killed by SIGKILL)"
        else:  # an ordinary exception is data: recorded once, not retried
            assert r["status"] == "failed" and n == 1
            assert r["error"].startswith("ValueError: controller.fault = 'raise' (attempt 0)")
    assert s.failed == 2
    assert s.retried == 2  # die_once, and die_always before its second death
    # each death was a different process
    assert all(len(set(tries[r["seed"]])) == len(tries[r["seed"]]) for r in rows)


@linux_only
def test_a_worker_killed_from_outside_loses_no_row(tmp_path):
    # the measured failure of the issue: SIGKILL one of two workers of a 12-row CLI sweep
    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=0.4)
    marker = uuid.uuid4().hex
    proc = subprocess.Popen([sys.executable, "-m", "pneuarm.cli", "sweep", str(path),
                             "--workers", "2", "--out", str(tmp_path / "out")],
                            env=env_with_marker(marker), stderr=subprocess.PIPE, text=True)
    try:
        def a_run_in_flight():  # started < 0.2 s ago, so it is still sleeping when killed
            done = attempts(log, "done")
            for p in log.glob("*.start"):
                seed, _, pid = (int(x) for x in p.name.split(".")[:3])
                if seed not in done and time.time() - p.stat().st_mtime < 0.2:
                    return seed, pid
            return None

        wait_for(lambda: len(attempts(log, "done")) >= 2, 60, "two finished runs")
        seed, pid = wait_for(a_run_in_flight, 30, "a run in flight")
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "killed by SIGKILL" in err and "running it again (2/3)" in err
    rows = read_results(tmp_path / "out").to_pylist()
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)
    assert attempts(log)[seed][0] == pid and len(attempts(log)[seed]) == 2
    assert sum(map(len, attempts(log).values())) == 13


@linux_only
def test_killed_parent_leaves_no_process_and_its_folder_is_locked_until_then(tmp_path, capsys):
    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=0.4)
    out = tmp_path / "out"
    marker = uuid.uuid4().hex
    proc = start_sweep_process(path, out, marker)
    try:
        wait_for(lambda: len(read_results(out)) >= 2, 60, "two recorded rows")
        # a second sweep into the same folder is refused while the first lives
        assert main(["sweep", str(path), "--out", str(out), "--workers", "0"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "another sweep is writing to this directory" in err[0]
        assert f"pid {proc.pid} " in err[0]
        family = marked_processes(marker)
        assert sum("spawn_main" in c for c in family.values()) == 2, family
        assert sum("resource_tracker" in c for c in family.values()) == 1, family
        proc.kill()
        proc.wait(timeout=10)
        t_kill = time.monotonic()
        wait_for(lambda: not marked_processes(marker), 10, "the workers and tracker to exit")
        exit_s = time.monotonic() - t_kill
    finally:
        proc.kill()
        proc.wait()
    assert exit_s < 5.0
    before = {r["run_id"]: r["wall_time_s"] for r in read_results(out).to_pylist()}
    assert 2 <= len(before) < 12, "the kill must land mid-sweep"
    # the dead sweep's lock does not block; the resume runs exactly the missing rows
    s = run_sweep(path, workers=0, out_dir=out, progress=False)
    assert (s.skipped, s.ran, s.failed) == (len(before), 12 - len(before), 0)
    rows = pq.read_table(s.results_path).to_pylist()
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)
    assert all(r["wall_time_s"] == before[r["run_id"]] for r in rows if r["run_id"] in before)
    tries = attempts(log)
    assert all(len(tries[r["seed"]]) == 1 for r in rows if r["run_id"] in before)
    assert not list((out / PARTS_DIR).iterdir())  # consolidated, no stale temporaries
    # the lock was released on return: the same folder is usable again, with nothing to do
    assert run_sweep(path, workers=2, out_dir=out, progress=False).ran == 0


def test_lock_names_its_holder_and_is_released(tmp_path):
    path, _ = write_sweep(tmp_path, [("none", [100.0])])
    out = tmp_path / "out"
    with ResultStore(out):
        with pytest.raises(SweepBusyError, match=rf"pid {os.getpid()} on "):
            run_sweep(path, workers=0, out_dir=out, progress=False)
        assert not (out / "results.parquet").exists()
    assert run_sweep(path, workers=0, out_dir=out, progress=False).ran == 1


def test_retry_failed_reruns_the_failed_rows_only(tmp_path, capsys):
    path, log = write_sweep(tmp_path, [("none", [250.0, 500.0]), ("raise_once", [300.0]),
                                       ("raise", [400.0])])
    out = tmp_path / "out"
    args = ["sweep", str(path), "--workers", "0", "--out", str(out)]
    assert main(args) == 0
    status = {fault_of(r): r["status"] for r in read_results(out).to_pylist()}
    assert status == {"none": "ok", "raise_once": "failed", "raise": "failed"}
    assert main(args) == 0  # a plain resume keeps the failed rows
    assert sum(map(len, attempts(log).values())) == 4
    assert main([*args, "--retry-failed"]) == 0
    rows = read_results(out).to_pylist()
    tries = attempts(log)
    for r in rows:
        assert len(tries[r["seed"]]) == (1 if fault_of(r) == "none" else 2)
        assert r["status"] == ("failed" if fault_of(r) == "raise" else "ok")
    ok = next(r for r in rows if fault_of(r) == "raise_once")
    assert ok["error"] is None and ok["rmse_mm"] == expected_rmse_mm(ok)


@linux_only
def test_ctrl_c_keeps_the_finished_rows_and_the_sweep_resumes(tmp_path):
    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=0.4)
    out = tmp_path / "out"
    marker = uuid.uuid4().hex
    # flush_s = 60: nothing is written before the interrupt unless the interrupt writes it
    proc = start_sweep_process(path, out, marker, flush_s=60.0, start_new_session=True)
    try:
        finished = wait_for(lambda: set(attempts(log, "done")) if len(attempts(log, "done")) >= 3
                            else None, 60, "three finished runs")
        time.sleep(1.0)  # their rows have reached the parent
        assert not read_results(out).num_rows
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal does: the whole process group
        _, err = proc.communicate(timeout=30)
        wait_for(lambda: not marked_processes(marker), 10, "the workers to exit")
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode != 0 and "KeyboardInterrupt" in err
    before = {r["seed"] for r in read_results(out).to_pylist()}
    assert finished <= before and len(before) < 12
    s = run_sweep(path, workers=0, out_dir=out, progress=False)
    assert (s.skipped, s.ran, s.failed) == (len(before), 12 - len(before), 0)
    assert len(pq.read_table(s.results_path)) == 12


def test_worker_death_bound_is_checked(tmp_path):
    path, _ = write_sweep(tmp_path, [("none", [100.0])])
    with pytest.raises(ValueError, match="max_worker_deaths = 0"):
        run_sweep(path, workers=1, out_dir=tmp_path / "out", max_worker_deaths=0)


# --------------------------------------------------------------------------------------------
# Dask: a real scheduler and real workers, one of them killed mid-sweep
# --------------------------------------------------------------------------------------------
def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dask_processes(tmp_path, n_workers, worker_args=(), scheduler_config=()):
    """A ``dask scheduler`` and ``n_workers`` ``dask worker`` processes on 127.0.0.1.

    ``scheduler_config``: (key, value) pairs of ``distributed.scheduler`` settings. Yields the
    scheduler address and the worker processes; on exit every process started here (and any
    child of theirs, found by the environment marker) is gone.
    """
    distributed = pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{free_port()}"
    marker = uuid.uuid4().hex
    env = env_with_marker(marker)
    for key, value in scheduler_config:
        env[f"DASK_DISTRIBUTED__SCHEDULER__{key.upper().replace('-', '_')}"] = str(value)
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1",
                               "--port", address.rsplit(":", 1)[1], "--no-dashboard"],
                              cwd=tmp_path, env=env, stderr=subprocess.DEVNULL)]
    try:
        workers = [subprocess.Popen([*dask, "worker", address, "--nthreads", "1", *worker_args,
                                     "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}",
                                     "--local-directory", str(tmp_path / f"w{i}")],
                                    cwd=tmp_path, env=env, stderr=subprocess.DEVNULL)
                   for i in range(n_workers)]
        procs += workers
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(n_workers, timeout=90)
        yield address, workers
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if Path("/proc/self/environ").exists():
            for pid in marked_processes(marker):
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)


def test_dask_worker_killed_mid_sweep_loses_no_row(tmp_path):
    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 7)]),
                                       ("die_once", [650.0]),
                                       ("none", [100.0 * k for k in range(7, 12)])], sleep_s=0.2)
    assert len(load_sweep(path).runs) == 12
    with dask_processes(tmp_path, 2, ["--no-nanny"]) as (address, workers):
        s = run_sweep(path, scheduler=address, out_dir=tmp_path / "out", progress=False)
        rows = pq.read_table(s.results_path).to_pylist()
        assert (len(rows), s.failed) == (12, 0)
        assert all(r["status"] == "ok" and r["rmse_mm"] == expected_rmse_mm(r) for r in rows)
        # the worker that ran the faulty run first is dead (SIGKILL); the survivor re-ran it
        died = next(r for r in rows if fault_of(r) == "die_once")
        tries = attempts(log)[died["seed"]]
        assert len(tries) == 2 and tries[0] != tries[1]
        assert sorted(w.poll() or 0 for w in workers) == [-signal.SIGKILL, 0]  # 0: alive
        assert next(w for w in workers if w.poll() is None).pid == tries[1]


@pytest.mark.slow  # three worker restarts by the nanny: 25-100 s on the shared 2-core machine
def test_dask_gives_up_on_a_run_after_allowed_failures(tmp_path):
    # one worker whose nanny restarts it; one death allowed per task. Dask charges a death to
    # every task it has placed on the worker: saturation 1.0 places only the running one
    path, log = write_sweep(tmp_path, [("die_always", [700.0]), ("die_once", [300.0]),
                                       ("none", [250.0])])
    config = (("allowed-failures", 1), ("worker-saturation", 1.0))
    with dask_processes(tmp_path, 1, scheduler_config=config) as (address, _):
        s = run_sweep(path, scheduler=address, out_dir=tmp_path / "out", progress=False)
    rows = {fault_of(r): r for r in pq.read_table(s.results_path).to_pylist()}
    assert (len(rows), s.failed, s.retried) == (3, 1, None)
    assert rows["die_always"]["status"] == "failed"
    assert rows["die_always"]["error"] == "worker died 2 times running it (Dask KilledWorker)"
    assert rows["die_once"]["status"] == rows["none"]["status"] == "ok"
    tries = attempts(log)
    assert [len(tries[rows[f]["seed"]]) for f in ("die_always", "die_once", "none")] == [2, 2, 1]
