"""The recording in a real browser: Rerun's web viewer in headless Chromium (slow: 2-7 min).

    pytest -m slow tests/test_browser.py      # screenshot: runs/browser/arm-track.png

``PNEUARM_SCREENSHOT`` names another file. Needs Debian's ``chromium`` (``apt-get install -y
chromium``) and the ``websockets`` package (``.[dev]``); skipped without them.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pneuarm.scenarios.run import run_scenario
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.record import ACTIVE_COLORS, blueprint_problems

ROOT = Path(__file__).resolve().parents[1]
MPC_THETA13_TAB = (909, 50)  # the tab's title on the 1600 x 900 page (after motion, valves & forces)


@pytest.mark.slow
def test_the_arm_recording_draws_in_the_web_viewer_without_blueprint_errors(tmp_path):
    """4 s of arm-track: the viewer logs no blueprint error and its 3-D view shows the arm's
    links (the blue of their material) within 7 minutes; then the θ13 MPC tab shows its
    active-constraint lanes (the orange of "active": θ13's band switches on and off). The
    screenshots are kept."""
    if shutil.which("chromium") is None and shutil.which("chromium-browser") is None:
        pytest.skip("no chromium (Debian: apt-get install -y chromium)")
    pytest.importorskip("websockets")
    from browser_check import check_recording

    run_scenario(load_scenario("arm-track", ["duration_s=4"]), tmp_path)
    rrd = tmp_path / "recording.rrd"
    assert blueprint_problems(rrd) == []
    shot = Path(os.environ.get("PNEUARM_SCREENSHOT", ROOT / "runs" / "browser" / "arm-track.png"))
    result = check_recording(rrd, shot, tabs={"mpc-theta13": MPC_THETA13_TAB})
    assert result.blueprint_errors == [] and result.link_pixels > 1000
    mpc = result.tabs["mpc-theta13"].astype(int)
    orange = np.all(np.abs(mpc - ACTIVE_COLORS[0]) < 30, axis=-1).sum()
    assert orange > 50, orange
    assert shot.stat().st_size > 50_000
    print(f"drawn after {result.seconds_to_draw:.0f} s; screenshot {shot}")
