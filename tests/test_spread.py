"""The spread of a scenario's metrics over starts moved by round-off-sized offsets
(pneuarm.study.spread, docs/arm_control.md)."""

import pytest

from pneuarm.scenarios.schema import load_scenario
from pneuarm.study.spread import main, spread


def test_the_same_start_gives_the_same_numbers():
    """delta = 0: every start is the scenario's own, so every metric is equal in every run."""
    result = spread(load_scenario("arm-track", ["duration_s=0.5"]), starts=2, delta=0.0)
    assert result and all(s["std"] == 0.0 for s in result.values())


def test_the_arm_amplifies_round_off_and_the_testbed_does_not():
    """Starts 1e-12 apart: the arm's tracking errors differ by far more than the offset within
    a few seconds (its loop amplifies round-off), the testbed PID's by no more than round-off."""
    arm = spread(load_scenario("arm-track", ["duration_s=4.0"]), starts=3, delta=1e-12)
    rel = max(arm[f"joints.{j}.rmse_deg"]["std"] / arm[f"joints.{j}.rmse_deg"]["mean"]
              for j in ("theta13", "theta35"))
    assert rel > 1e-6
    bed = spread(load_scenario("testbed-sine", ["duration_s=2.0"]), starts=3, delta=1e-12)
    assert bed["rmse_mm"]["std"] / bed["rmse_mm"]["mean"] < 1e-8


@pytest.mark.parametrize(("args", "message"), [
    (["--starts", "1"], "starts = 1"),
    (["--delta=-1e-3"], "delta = -0.001"),
    (["--delta", "nan"], "delta = nan"),
])
def test_bad_options_name_the_option(capsys, args, message):
    assert main(["--scenario", "testbed-sine", "--set", "duration_s=0.1", *args]) == 2
    assert message in capsys.readouterr().err
