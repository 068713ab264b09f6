"""The command line as a real process: exit codes, Ctrl-C (130, sweeps resume) and closed pipes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
CLI = [sys.executable, "-m", "pneuarm.cli"]


def _run(args, **kw):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, env=ENV, timeout=120, **kw)


@pytest.mark.parametrize(("args", "field"), [
    (["run", "--set", "seed=1.5"], "seed = 1.5"),
    (["run", "--duration", "abc"], "--duration"),
    (["experiment", "sine", "--controller", "pid", "--set", "reference.freq_hz=abc"], "reference.freq_hz"),
])
def test_bad_input_exits_2_with_one_line(args, field, tmp_path):
    p = _run(args, cwd=tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in p.stderr
    assert list(tmp_path.iterdir()) == []  # no runs/ folder


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def spawn():
    """Popen that never leaves a process behind, whatever the test does."""
    procs = []

    def start(args):
        # SIGINT at its default in the child, as in a terminal: a test runner started as a
        # background job (SIGINT ignored, inherited across exec) must not hide Ctrl-C handling
        procs.append(subprocess.Popen([*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True, env=ENV, preexec_fn=_default_sigint))
        return procs[-1]

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


def _interrupt(proc) -> str:
    """Ctrl-C; pressed again if the first landed where a library swallowed it (numba ignores a
    KeyboardInterrupt raised inside its JIT compiler's callbacks), as a user would."""
    for _ in range(5):
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=10)[1]
        except subprocess.TimeoutExpired:
            continue
    raise TimeoutError("Ctrl-C did not stop the process")


def _wait_for(predicate, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError("the process did not get going")
        time.sleep(0.05)


def test_ctrl_c_exits_130_with_one_line(tmp_path, spawn):
    # a short run first fills numba's on-disk cache: a Ctrl-C that lands inside a JIT compile
    # is reported by Python as an "exception ignored" in numba's ctypes callback
    assert _run(["run", "--scenario", "testbed-sine", "--duration", "0.1", "--no-record",
                 "--out", str(tmp_path / "warm")]).returncode == 0
    out = tmp_path / "run"
    proc = spawn(["run", "--scenario", "testbed-sine", "--duration", "600", "--no-record",
                  "--out", str(out)])
    _wait_for(out.exists)  # validated and simulating
    time.sleep(0.5)
    t0 = time.monotonic()
    err = _interrupt(proc)
    # heard at once: the compiled ticks hand back to Python every 0.25 s of simulated time
    # (one compiled call for the whole 600 s took 40 s to stop)
    assert time.monotonic() - t0 < 10.0
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["pneuarm: interrupted"]


SWEEP = textwrap.dedent("""
    name = "interrupt"
    experiments = ["pneuarm.study.synthetic:run"]
    operating_points = "all"
    repeats = 3
    [experiment."pneuarm.study.synthetic:run"]
    n_steps = 20000
    [[controllers]]
    name = "pd"
    [controllers.grid]
    kp = [250.0, 500.0, 1000.0, 2000.0]
""")


def test_ctrl_c_during_a_sweep_exits_130_and_the_sweep_resumes(tmp_path, spawn):
    from pneuarm.study.sweep_spec import load_sweep
    from pneuarm.study.sweep_store import read_results

    (tmp_path / "s.toml").write_text(SWEEP)
    out = tmp_path / "out"
    args = ["sweep", str(tmp_path / "s.toml"), "--workers", "0", "--out", str(out)]
    proc = spawn(args)
    _wait_for(lambda: any((out / "parts").glob("part-*.parquet")) if (out / "parts").exists() else False)
    err = _interrupt(proc)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]  # (the progress bar writes to stderr before it)
    assert last.startswith("pneuarm: interrupted") and "resumes" in last and "Traceback" not in err
    done = read_results(out).num_rows
    total = len(load_sweep(tmp_path / "s.toml").runs)
    assert 0 < done < total
    again = _run(args)
    assert again.returncode == 0, again.stderr
    table = read_results(out)
    assert table.num_rows == total and len(set(table.column("run_id").to_pylist())) == total


def test_a_closed_pipe_is_quiet():
    """``pneuarm controllers --plant arm | head -1``: the output (32 kB) is more than the 4 kB
    pipe holds, so the process writes into a closed pipe; no 'Broken pipe', no traceback."""
    import fcntl

    full = _run(["controllers", "--plant", "arm"])
    assert full.returncode == 0 and len(full.stdout) > 16_000
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    proc = subprocess.Popen([*CLI, "controllers", "--plant", "arm"], stdout=w,
                            stderr=subprocess.PIPE, env=ENV)
    os.close(w)
    try:
        with os.fdopen(r, "rb") as reader:
            assert reader.readline().startswith(b"impedance:")
        err = proc.communicate(timeout=60)[1].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert err == ""
    assert proc.returncode == 141  # 128 + SIGPIPE: the pipe did close under it
