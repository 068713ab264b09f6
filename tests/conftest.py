"""Test-session set-up shared by every test file."""

import pytest


@pytest.fixture
def runner_calls(monkeypatch) -> list[int]:
    """``[n]``: how many times the compiled runner (``pneuarm.sim.loop.run_ticks``) has been
    called since the test set ``n`` (0 at the start)."""
    import pneuarm.sim.loop as loop_module

    calls = [0]
    runner = loop_module.run_ticks

    def counted(*args):
        calls[0] += 1
        return runner(*args)

    monkeypatch.setattr(loop_module, "run_ticks", counted)
    return calls


def pytest_configure(config) -> None:
    """Fill numba's on-disk cache (``~/.cache/pneuarm-numba/<hash of the sources>``) once,
    in the process that starts the session, before pytest-xdist starts its workers: without
    it each worker, and each subprocess a test starts (the CLI, the notebooks), compiled the
    same kernels cold (about a minute each since the MPCs step inside the compiled ticks).
    A warm cache makes this a few seconds."""
    if hasattr(config, "workerinput") or config.option.collectonly:
        return  # a worker: the session's first process filled the cache
    import sys

    print("pneuarm: filling numba's cache (about a minute after a source change)",
          file=sys.stderr, flush=True)
    from pneuarm.scenarios.run import simulate_scenario
    from pneuarm.scenarios.schema import load_scenario

    # the slider-crank runner with its controllers (arm and testbed share it), the testbed's
    # own kernels (what the CLI tests' subprocesses run), the transmission runner (custom
    # robots); a subprocess that compiles while a worker writes the same cache can lose the
    # entries and compile again, where Ctrl-C lands in numba's compiler and is not heard
    for name in ("arm-track", "testbed-sine", "pendulum-lift"):
        simulate_scenario(load_scenario(name, ["duration_s=0.05"]))
