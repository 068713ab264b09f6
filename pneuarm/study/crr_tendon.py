"""The CRR arm's scenarios on its tendon model (``pneuarm.plants.custom.crr``) beside the
slider-crank arm: the same axes, controllers, references and events on both.

    python -m pneuarm.study.crr_tendon      # docs/your_robot.md, "The CRR arm written this way"
"""

from __future__ import annotations

import dataclasses
from typing import Any

from pneuarm.plants.custom.crr import crr_robot, inertia_difference
from pneuarm.plants.custom.scenario import HingeOptions
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import ScenarioSpec, load_scenario
from pneuarm.sim.events import Impact


def custom_crr_scenario(name: str, sets: tuple[str, ...] = ()) -> ScenarioSpec:
    """An arm scenario run on the tendon model: the same axes, controllers, references,
    pushes and bound changes (impacts need the arm's hand and are refused)."""
    scn = load_scenario(name, sets)
    if scn.plant != "arm":
        raise ValueError(f"scenario {name!r}: not an arm scenario")
    if any(isinstance(e, Impact) for e in scn.events):
        raise ValueError(f"scenario {name!r}: impacts need the slider-crank arm's hand")
    robot = crr_robot(scn.plant_params.arm, scn.plant_params.actuator)
    axes = {a: dataclasses.replace(ax, options=HingeOptions(**dataclasses.asdict(ax.options)))
            for a, ax in scn.axes.items()}  # a custom robot's joint keys: the arm's and a start
    return dataclasses.replace(scn, plant="custom", plant_params=robot, axes=axes)


LIGHT_CYLINDER_SETS = tuple(f"plant.arm.{k}={v * 0.1!r}" for k, v in (
    ("m2a_kg", 0.3250), ("m2b_kg", 0.0822), ("m4a_kg", 0.3250), ("m4b_kg", 0.0987),
    ("i2a_p_kg_m2", 2.6e-3), ("i2b_q_kg_m2", 2.7e-4), ("i4a_g4a_kg_m2", 5.3e-3), ("i4b_t_kg_m2", 3.3e-4)))
"""``--set`` overrides that make the slider-crank arm's barrels and pistons 10x lighter (App. D.2
values / 10): the cause of the difference turned down on the slider-crank side (1000x lighter
pistons open the soft loop constraints beyond their invariant, 0.5 mm)."""


def compare(names: tuple[str, ...] = ("arm-track", "arm-push-link3", "arm-push-link5")) -> list[dict[str, Any]]:
    """Per scenario: the arm metrics of the slider-crank model, of the slider-crank model with
    10x lighter cylinders, and of the tendon model."""
    rows = []
    for name in names:
        slider, _, _ = simulate_scenario(load_scenario(name))
        light, _, _ = simulate_scenario(load_scenario(name, LIGHT_CYLINDER_SETS))
        tendon, _, _ = simulate_scenario(custom_crr_scenario(name))
        rows.append({"scenario": name, "slider_crank": slider["joints"], "light_cylinders": light["joints"],
                     "tendon": tendon["joints"], "tendon_pushes": tendon["pushes"]})
    return rows


def _print_comparison() -> None:
    diff = inertia_difference()
    print("cylinder bodies' share of the joint inertia (max over a 9 x 9 grid of the workspace):")
    print(f"  dM11/M11 <= {100 * diff['dM11_rel_max']:.2f} %, dM22/M22 <= {100 * diff['dM22_rel_max']:.2f} %; "
          f"|dg13| <= {diff['dg13_nm_max']:.4f} N m, |dg35| <= {diff['dg35_nm_max']:.4f} N m")
    print("| scenario | joint | RMSE deg: slider-crank / light cylinders / tendon "
          "| max deflection deg: slider-crank / light / tendon |")
    print("|---|---|---|---|")
    for row in compare():
        for j in ("theta13", "theta35"):
            s, li, t = row["slider_crank"][j], row["light_cylinders"][j], row["tendon"][j]
            print(f"| {row['scenario']} | {j} | {s['rmse_deg']:.3f} / {li['rmse_deg']:.3f} / {t['rmse_deg']:.3f} "
                  f"| {s['max_deflection_deg']:.2f} / {li['max_deflection_deg']:.2f} / {t['max_deflection_deg']:.2f} |")


if __name__ == "__main__":
    _print_comparison()
