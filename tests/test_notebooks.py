"""The notebooks execute in their short mode, without errors, and draw their figures.

Each notebook runs in a fresh kernel on this interpreter (a kernel spec written to a temporary
JUPYTER_PATH, so no installed kernel or network is needed), in a temporary working directory,
with ``PNEUARM_NOTEBOOK_MODE=short``; outputs go to ``outputs/`` there.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
KERNEL = "pneuarm-test-python"
# notebook -> figure files it must write into figures/
FIGURES = {
    "01_actuator.ipynb": {"01_flow_map.png", "01_fig13_open_loop.png",
                          "01_fig14_16_closed_loop.png", "01_stiffness_stroke.png"},
    "02_benchmarks_and_mpc.ipynb": {"02_fig34_46_stiffness_accuracy.png",
                                    "02_fig50_bound_vs_target.png"},
    "03_arm.ipynb": {"03_fig55_track.png", "03_fig56_arm-push-link3.png",
                     "03_fig57_59_arm-push-link5.png", "03_fig58_impacts.png",
                     "03_fig60_mpc_pid.png", "03_fig61_stiffness_steps.png",
                     "03_env_tracking.png"},
}


@pytest.fixture(scope="module")
def kernel_path(tmp_path_factory) -> Path:
    """A JUPYTER_PATH holding a kernel spec that runs this interpreter (the .venv python)."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "pneuarm (test)", "language": "python"}))
    return root


def test_every_notebook_is_listed():
    assert {p.name for p in NOTEBOOKS.glob("*.ipynb")} == set(FIGURES)


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_notebook_has_no_committed_outputs(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{name}: clear its outputs"


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_notebook_runs_in_short_mode(name, kernel_path, tmp_path, monkeypatch):
    monkeypatch.setenv("JUPYTER_PATH", str(kernel_path))
    monkeypatch.setenv("PNEUARM_NOTEBOOK_MODE", "short")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = NotebookClient(nb, kernel_name=KERNEL, timeout=240,
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on any failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "mode: short" in text
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.data]
    assert len(images) >= len(FIGURES[name])
    out = tmp_path / "outputs"  # the notebooks' (git-ignored) output folder
    written = {p.name for p in (out / "figures").glob("*.png") if p.stat().st_size > 10_000}
    assert FIGURES[name] <= written
    if name == "03_arm.ipynb":  # Fig. 58: both arms struck, each giving way, each force bounded
        from pneuarm.plants.hand import strike_force_bound_n

        fig58 = json.loads((out / "03_fig58_peaks.json").read_text())
        # (the MPC against the stiff PID, measured with the compliant hand: docs/fidelity.md's
        # claims table; the rigid hand's 30 % came from its 31 mm penetration, issue 26)
        bound = strike_force_bound_n(0.8, 0.03)
        for name in ("arm-impacts", "arm-impacts-pid"):
            assert 10.0 < fig58["contact_n"][name] < bound, fig58
            assert fig58["deflection_deg"][name] > 1.0, fig58
