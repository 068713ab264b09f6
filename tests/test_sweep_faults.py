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
import threading
import time
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from faulty_experiment import attempts

from pneuarm.cli import main
from pneuarm.study import synthetic
from pneuarm.study.executors import ExecutorLost
from pneuarm.study.sweep import run_sweep
from pneuarm.study.sweep_spec import load_sweep
from pneuarm.study.sweep_store import (
    IDENTITY_FILE,
    LOCK_FILE,
    PARTS_DIR,
    RESULTS_FILE,
    ResultStore,
    SweepBusyError,
    read_results,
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
    with ResultStore(out, load_sweep(path)):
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
    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=1.0)  # long enough that the interrupt lands mid-sweep on a loaded machine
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


# --------------------------------------------------------------------------------------------
# executor faults: bad, unreachable, wrong-protocol, vanishing schedulers, clusters without
# workers; foreign and corrupt folders. Every refusal leaves the folder as it was.
# --------------------------------------------------------------------------------------------
def snapshot(root):
    """Every file and folder under ``root`` with its bytes (None: no such folder)."""
    if not root.exists():
        return None
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(root.rglob("*"))}


def refused(argv, capsys, *expect):
    """``pneuarm ARGV`` exits 2 with one line on stderr naming each of ``expect``."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pneuarm: error: "), err
    for text in expect:
        assert text in err[0], (text, err[0])
    assert "Traceback" not in err[0]
    return err[0]


@pytest.mark.parametrize("address, expect", [
    ("", "empty"),
    ("   ", "empty"),
    ("not an address", "not an address"),
    ("http://127.0.0.1:9", "'http' is not a Dask protocol"),
    ("https://127.0.0.1:8787/status", "'https' is not a Dask protocol"),
    ("tcp://127.0.0.1", "no port"),
    ("tcp://:8786", "not an address"),
    ("tcp://127.0.0.1:0", "port '0'"),
    ("tcp://127.0.0.1:99999", "port '99999'"),
    ("tcp://127.0.0.1:x", "port 'x'"),
])
def test_a_malformed_scheduler_address_is_refused_before_any_file(tmp_path, capsys, address, expect):
    path, _ = write_sweep(tmp_path, [("none", [100.0])])
    new, empty = tmp_path / "new", tmp_path / "empty"
    empty.mkdir()
    for out in (new, empty):
        refused(["sweep", str(path), "--scheduler", address, "--out", str(out)], capsys,
                " ".join(f"--scheduler {address!r}".split()), expect)  # one line: blanks folded
    assert not new.exists() and not list(empty.iterdir())
    with pytest.raises(ValueError, match=f"scheduler = {address!r}"):
        run_sweep(path, scheduler=address, out_dir=new, progress=False)
    assert not new.exists()


def test_local_worker_options_with_a_scheduler_are_refused_not_ignored(tmp_path, capsys):
    path, _ = write_sweep(tmp_path, [("none", [100.0])])
    out = tmp_path / "out"
    refused(["sweep", str(path), "--workers", "2", "--scheduler", "tcp://127.0.0.1:9", "--out",
             str(out)], capsys, "--workers 2", "not used with --scheduler")
    with pytest.raises(ValueError, match="max_worker_deaths = 2: not used with scheduler"):
        run_sweep(path, scheduler="tcp://127.0.0.1:9", max_worker_deaths=2, out_dir=out)
    assert not out.exists()


@contextlib.contextmanager
def tcp_server(reply, close=False):
    """A server on loopback that sends ``reply`` (bytes, or None: nothing) to each connection,
    then holds it open (or closes it)."""
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve():
        server.settimeout(0.1)
        held = []
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            held.append(conn)
            if reply is not None:
                with contextlib.suppress(OSError):
                    conn.sendall(reply)
            if close:
                conn.close()
        for conn in held:
            conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        thread.join()
        server.close()


def test_an_unreachable_scheduler_fails_fast_and_leaves_nothing(tmp_path, capsys):
    path, _ = write_sweep(tmp_path, [("none", [100.0, 200.0])])
    done = tmp_path / "done"  # a folder of this sweep, finished on local workers
    assert run_sweep(path, workers=0, out_dir=done, progress=False).ran == 2
    before = snapshot(done)
    address = f"tcp://127.0.0.1:{free_port()}"  # nobody listens
    for out in (tmp_path / "new", done):
        t0 = time.monotonic()
        refused(["sweep", str(path), "--scheduler", address, "--out", str(out)], capsys,
                f"cannot connect to the Dask scheduler at {address}", "refused")
        assert time.monotonic() - t0 < 5.0  # not Dask's 30 s of retries
        assert not (out / LOCK_FILE).exists() or out == done
    assert not (tmp_path / "new").exists() and snapshot(done) == before


@pytest.mark.parametrize("reply, close, expect", [
    (b"HTTP/1.0 200 OK\r\nContent-Type: text/plain\r\n\r\nhello" * 4, False, "answered b'HTTP/1.0'"),
    ((40).to_bytes(8, "little") + bytes(range(40)), False, "not Dask's protocol"),  # a plausible size
    (b"\x00" * 3, True, "sent b'\\x00\\x00\\x00' and closed"),
    (None, True, "closed the connection"),
    (None, False, "sent nothing within 1 s"),
])
def test_a_server_that_is_not_dask_is_named_quickly(tmp_path, capsys, reply, close, expect):
    # what Dask's client did with the first: "MemoryError: Unable to allocate 3.01 EiB"
    from pneuarm.study.executors import DaskCluster

    path, _ = write_sweep(tmp_path, [("none", [100.0])])
    out = tmp_path / "out"
    with tcp_server(reply, close) as address:
        t0 = time.monotonic()
        if reply is None and not close:  # silent: bounded by the connect timeout, shortened here
            with pytest.raises(ConnectionError, match=f"{address} is not a Dask scheduler: it {expect}"):
                run_sweep(path, out_dir=out, progress=False,
                          executor=DaskCluster(address, connect_timeout_s=1.0))
        else:
            refused(["sweep", str(path), "--scheduler", address, "--out", str(out)], capsys,
                    f"{address} is not a Dask scheduler", expect)
        assert time.monotonic() - t0 < 5.0
    assert not out.exists()


def in_process_cluster():
    """A Dask scheduler and one single-threaded worker in this process, on loopback TCP (the
    faulty experiment's "none" runs only: a worker thread must not kill the test process)."""
    distributed = pytest.importorskip("distributed")
    return distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                    protocol="tcp", host="127.0.0.1", dashboard_address=None)


def stop_after(log, n_done, action):
    """Call ``action()`` from a thread once ``n_done`` runs have finished."""
    def watch():
        wait_for(lambda: len(attempts(log, "done")) >= n_done, 60, f"{n_done} finished runs")
        action()

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def check_stopped_sweep_resumes(path, out, log, exc_info, expect):
    """After an executor was lost: its message, the rows kept, the folder's log, the resume."""
    message = str(exc_info.value)
    assert expect in message and "finished and are kept in" in message, message
    assert "the same command runs them" in message
    rows = read_results(out).to_pylist()
    done = attempts(log, "done")
    assert 1 <= len(rows) < 12 and all(r["status"] == "ok" for r in rows)  # no row invented
    assert all(r["seed"] in done and r["rmse_mm"] == expected_rmse_mm(r) for r in rows)
    session = json.loads((out / IDENTITY_FILE).read_text())["sessions"][-1]
    assert session["outcome"].startswith("stopped: ") and expect in session["outcome"]
    assert session["ran"] == len(rows) and session["executor"].startswith("Dask at tcp://")
    s = run_sweep(path, workers=0, out_dir=out, progress=False)
    assert (s.skipped, s.ran, s.failed) == (len(rows), 12 - len(rows), 0)
    assert all(len(attempts(log)[r["seed"]]) == 1 for r in rows)  # kept rows were not re-run


def test_a_scheduler_that_vanishes_mid_sweep_keeps_the_finished_runs(tmp_path):
    # before: every unfinished run became a failed row ("FutureCancelledError"), which a
    # plain resume then kept
    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=0.1)
    out = tmp_path / "out"
    cluster = in_process_cluster()
    try:
        watcher = stop_after(log, 3, cluster.close)
        t0 = time.monotonic()
        with pytest.raises(ExecutorLost) as exc_info:
            run_sweep(path, scheduler=cluster.scheduler_address, out_dir=out, progress=False)
        assert time.monotonic() - t0 < 30.0
        watcher.join()
    finally:
        cluster.close()
    check_stopped_sweep_resumes(path, out, log, exc_info,
                                f"the Dask scheduler at {cluster.scheduler_address} went away")


def test_a_cluster_left_without_workers_stops_the_sweep(tmp_path):
    # before: the sweep waited for ever once the last worker was gone
    from pneuarm.study.executors import DaskCluster

    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=0.1)
    out = tmp_path / "out"
    cluster = in_process_cluster()
    try:
        watcher = stop_after(log, 3, lambda: cluster.scale(0))
        executor = DaskCluster(cluster.scheduler_address, no_workers_timeout_s=1.0)
        with pytest.raises(ExecutorLost) as exc_info:
            run_sweep(path, out_dir=out, progress=False, executor=executor)
        watcher.join()
    finally:
        cluster.close()
    check_stopped_sweep_resumes(path, out, log, exc_info, "has had no worker for 1 s")


@pytest.mark.slow  # a dask scheduler and worker as processes: 10-30 s on the shared machine
def test_a_killed_last_dask_worker_stops_the_sweep(tmp_path):
    from pneuarm.study.executors import DaskCluster

    path, log = write_sweep(tmp_path, [("none", [100.0 * k for k in range(1, 13)])], sleep_s=0.2)
    out = tmp_path / "out"
    with dask_processes(tmp_path, 1, ["--no-nanny"]) as (address, workers):
        stop_after(log, 3, lambda: os.kill(workers[0].pid, signal.SIGKILL))
        with pytest.raises(ExecutorLost) as exc_info:
            run_sweep(path, out_dir=out, progress=False,
                      executor=DaskCluster(address, no_workers_timeout_s=2.0))
        assert workers[0].wait(timeout=10) == -signal.SIGKILL
    check_stopped_sweep_resumes(path, out, log, exc_info, "has had no worker for 2 s")


# ---- folders: one sweep each; foreign and corrupt ones refused by name, untouched -----------
def sweep_a_and_b(tmp_path):
    """Sweep 'a' run into its folder, and sweep 'b' (another sweep of the same experiment)."""
    a, _ = write_sweep(tmp_path, [("none", [100.0, 200.0]), ("raise", [300.0])], name="a")
    b, _ = write_sweep(tmp_path, [("none", [400.0])], name="b")
    out = tmp_path / "d"
    assert main(["sweep", str(a), "--workers", "0", "--out", str(out)]) == 0
    return a, b, out


def test_another_sweep_is_refused_naming_both_before_anything_is_written(tmp_path, capsys):
    # before: B's rows were appended to A's results.parquet, silently
    a, b, out = sweep_a_and_b(tmp_path)
    capsys.readouterr()
    identity = json.loads((out / IDENTITY_FILE).read_text())
    assert (identity["sweep"], identity["spec_sha256"]) == ("a", load_sweep(a).spec_sha256)
    assert identity["source"] == str(a.resolve()) and identity["runs"] == 3
    before = snapshot(out)
    for extra in ([], ["--retry-failed"]):
        refused(["sweep", str(b), "--workers", "0", "--out", str(out), *extra], capsys,
                f"'{out}' holds sweep 'a' (spec {identity['spec_sha256'][:8]}, from {a.resolve()}",
                f"not sweep 'b' (spec {load_sweep(b).spec_sha256[:8]}, from {b}")
    # the same name, one run more: another specification, refused as such
    a2 = tmp_path / "a2.toml"
    a2.write_text(a.read_text().replace("kp = [100.0, 200.0]", "kp = [100.0, 200.0, 250.0]"))
    refused(["sweep", str(a2), "--workers", "0", "--out", str(out)], capsys,
            "not sweep 'a'", "the same name, another specification")
    with pytest.raises(ValueError, match="holds sweep 'a'"):  # the Python API too
        run_sweep(b, workers=0, out_dir=out, progress=False)
    assert snapshot(out) == before
    assert main(["sweep", str(a), "--workers", "0", "--out", str(out), "--retry-failed"]) == 0


def test_a_folder_that_is_not_a_sweep_folder_is_refused(tmp_path, capsys):
    a, _ = write_sweep(tmp_path, [("none", [100.0])], name="a")
    mine = tmp_path / "mine"
    (mine / "data").mkdir(parents=True)
    (mine / "notes.txt").write_text("mine")
    before = snapshot(mine)
    refused(["sweep", str(a), "--workers", "0", "--out", str(mine)], capsys,
            f"'{mine}' is not a sweep folder", "'data', 'notes.txt'", "sweep.json")
    assert snapshot(mine) == before


def test_a_results_table_of_another_sweep_is_refused(tmp_path, capsys):
    a, b, out = sweep_a_and_b(tmp_path)
    capsys.readouterr()
    for name, content in (("copied", (out / RESULTS_FILE).read_bytes()),
                          ("foreign", None)):
        folder = tmp_path / name
        folder.mkdir()
        if content is None:  # a Parquet table, but not a sweep's
            pq.write_table(pa.table({"x": [1.0, 2.0]}), folder / RESULTS_FILE)
        else:  # sweep a's table without its sweep.json, as a folder from before identities
            (folder / RESULTS_FILE).write_bytes(content)
        before = snapshot(folder)
        expect = ("holds results of sweep 'a', not 'b'" if content is not None
                  else "is not a sweep results table (no column 'run_id')")
        refused(["sweep", str(b), "--workers", "0", "--out", str(folder)], capsys,
                f"{str(folder / RESULTS_FILE)!r}", expect)
        assert snapshot(folder) == before
    # the folder from before identities is taken over by its own sweep: nothing to re-run
    s = run_sweep(a, workers=0, out_dir=tmp_path / "copied", progress=False)
    assert (s.skipped, s.ran) == (3, 0)
    assert json.loads((tmp_path / "copied" / IDENTITY_FILE).read_text())["sweep"] == "a"


@pytest.mark.parametrize("damaged", [RESULTS_FILE, f"{PARTS_DIR}/part-1.parquet", IDENTITY_FILE])
def test_a_corrupt_file_is_named_and_nothing_is_written(tmp_path, capsys, damaged):
    # before (results.parquet, --retry-failed): pyarrow's message, and a part file written
    a, _, out = sweep_a_and_b(tmp_path)
    capsys.readouterr()
    (out / damaged).write_bytes(b"PAR1 not really" * 7)
    before = snapshot(out)
    for extra in (["--retry-failed"], []):
        refused(["sweep", str(a), "--workers", "0", "--out", str(out), *extra], capsys,
                f"{str(out / damaged)!r}", "move it away")
        assert snapshot(out) == before
