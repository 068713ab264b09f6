"""The studies behind issue 29's tables: the arm figures over seeded perturbed starts (mean and
range), every figure under both configurations in docs/claims.json, and the claims' columns
that change one controller's parameters."""

import json
from pathlib import Path

import numpy as np
import pytest

from pneuarm.study import arm_figures
from pneuarm.study.arm_figures import (
    FIGURES,
    START_DELTA_RAD,
    START_SEED,
    STARTS,
    measure_figure,
    table_from_cells,
)
from pneuarm.study.claims import IDEAL
from pneuarm.study.claims_rows import CONTROLLER_COLUMNS, NO_INTEGRAL, Cells
from pneuarm.study.spread import start_offsets

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_seeded_starts_are_reproducible_distinct_and_within_delta():
    a, b = start_offsets(6, 1e-12, seed=3), start_offsets(6, 1e-12, seed=3)
    assert a == b and a[0] == 0.0 and len(set(a)) == 6
    assert all(abs(x) <= 1e-12 for x in a) and any(x < 0 for x in a) and any(x > 0 for x in a)
    assert start_offsets(6, 1e-12, seed=4) != a
    assert start_offsets(3, 2e-12) == [0.0, 2e-12, 4e-12]  # no seed: k * delta, as before
    with pytest.raises(ValueError, match="seed = 1.5"):
        start_offsets(3, 1e-12, seed=1.5)


def test_a_figure_runs_from_the_seeded_starts_and_keeps_every_value(monkeypatch):
    """measure_figure reads the figure once per start, from the documented seed's offsets, and
    its spread's mean, min and max are those of the readings."""
    seen = []

    def reading(scn, offset):
        seen.append(offset)
        return {"x": 1.0 + 1e12 * offset}

    monkeypatch.setitem(arm_figures.FIGURES, "fig55", ("arm-track", (), reading))
    out = measure_figure("fig55", "thesis")
    assert STARTS >= 5 and seen == start_offsets(STARTS, START_DELTA_RAD, START_SEED)
    values = 1.0 + 1e12 * np.array(seen)
    assert out["x"]["values"] == pytest.approx(values.tolist())
    assert (out["x"]["mean"], out["x"]["min"], out["x"]["max"]) == pytest.approx(
        (values.mean(), values.min(), values.max()))


def test_the_figures_table_gives_mean_and_range():
    spread = {k: dict(mean=1.0, std=0.5, min=0.5, max=1.5) for k in ("theta13.rmse_deg", "theta35.rmse_deg")}
    spread |= {k: dict(mean=12.34, std=1e-9, min=12.34 - 1e-9, max=12.34 + 1e-9)  # rounds to one value
               for k in ("theta13.rmse_piston_mm", "theta35.rmse_piston_mm")}
    cells = {json.dumps(["arm", "fig55", "thesis", 5]): spread}
    lines = table_from_cells(cells)
    assert "thesis (5 starts)" in lines[0] and "pneuarm (0 starts)" in lines[0]
    row = next(line for line in lines if line.startswith("| Fig. 55:"))
    pneuarm, thesis = row.split(" | ")[1:3]
    assert pneuarm == "–" and thesis == "1.00 (0.50-1.50) / 1.00 (0.50-1.50) / 12.3 / 12.3"


def test_every_arm_figure_has_its_spread_under_both_configurations():
    """docs/claims.json holds every figure of arm_figures under the pneuarm and the thesis
    configuration, each over STARTS starts (the figures' table and the claims read them)."""
    cells = json.loads((DOCS / "claims.json").read_text())["cells"]
    for fig in FIGURES:
        for cfg in ("pneuarm", "thesis"):
            spread = cells.get(json.dumps(["arm", fig, cfg, STARTS]))
            assert spread, (fig, cfg)
            assert all(len(s["values"]) == STARTS for s in spread.values()), (fig, cfg)


def test_a_controller_column_changes_only_its_controller():
    """A column of CONTROLLER_COLUMNS is the ideal plant with its controller's parameters
    changed; the claim's other controllers are the ideal column's runs."""
    def key(ctrl, params):
        return json.dumps(["testbed", "release", ctrl, IDEAL, params], sort_keys=True)

    push = {"experiment.push_m": 0.015}
    target, extra = CONTROLLER_COLUMNS[NO_INTEGRAL]
    store = {key(target, {**push, "kp_n_per_m": 15000.0, **extra}): {"interaction_force_n": 225.0},
             key("impedance", {**push, "stiffness_n_per_m": 10000.0}): {"interaction_force_n": 144.0}}
    cells = Cells(store)  # every key present: nothing runs
    assert cells.testbed("release", "pid", NO_INTEGRAL, kp_n_per_m=15000.0, **push)["interaction_force_n"] == 225.0
    assert cells.testbed("release", "impedance", NO_INTEGRAL, stiffness_n_per_m=10000.0, **push)["interaction_force_n"] == 144.0
    assert len(store) == 2


def test_the_largest_torque_command_stays_within_each_joints_limit():
    """Fig. 55's reading of the largest torque command: the joint's command (N m), within the
    scenario's f_max (θ13 10 N m, θ35 3 N m) and reaching a good part of it (it is not the
    piston force in N, which is 10-100 times larger)."""
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.study.spread import run_from_start

    trace, plant, _ = run_from_start(load_scenario("arm-track", ["duration_s=3.0"]))
    out = arm_figures.tracking(trace, plant)
    for joint, limit in (("theta13", 10.0), ("theta35", 3.0)):
        assert 0.05 * limit < out[f"{joint}.max_torque_nm"] <= limit * (1 + 1e-9), joint
