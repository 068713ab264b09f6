"""Measured results of the arm scenarios for docs/arm_control.md.

    python -m pneuarm.study.arm > docs/arm_control_results.md

Runs every arm scenario, the per-push / per-strike figures, and the control options (constant
vs LTV model, gravity-only vs cross-joint feedforward, disturbance model), and prints markdown.
"""

from __future__ import annotations

import numpy as np

from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import list_scenarios, load_scenario


def run_arm_scenario(scn):
    """(metrics, (trace, plant)) of one scenario run."""
    metrics, trace, plant = simulate_scenario(scn)
    return metrics, (trace, plant)


def _deg(x):
    return np.degrees(x)


def scenario_table() -> list[str]:
    rows = ["| scenario | θ13 RMSE deg (piston mm) | θ35 RMSE deg (piston mm) | max deflection θ13 / θ35 deg | max interaction N |",
            "|---|---|---|---|---|"]
    for name in sorted(n for n in list_scenarios() if n.startswith("arm-")):
        m, _ = run_arm_scenario(load_scenario(name))
        a, b = m["joints"]["theta13"], m["joints"]["theta35"]
        rows.append(f"| {name} | {a['rmse_deg']:.2f} ({a['rmse_piston_mm']:.2f}) | {b['rmse_deg']:.2f} ({b['rmse_piston_mm']:.2f}) | "
                    f"{a['max_deflection_deg']:.1f} / {b['max_deflection_deg']:.1f} | {m['max_interaction_force_n']:.1f} |")
    # (speed: pneuarm bench arm; a scenario's timings.json has its wall time and solve times)
    return rows


def strikes() -> list[str]:
    rows = ["| strike (start s) | peak contact, MPC N | peak contact, stiff PID N |", "|---|---|---|"]
    (_, (mpc, _)), (_, (pid, _)) = (run_arm_scenario(load_scenario("arm-impacts")),
                                    run_arm_scenario(load_scenario("arm-impacts-pid")))
    t = mpc["t"]
    for start in (4.0, 7.0, 10.0, 13.0):
        w = (t >= start) & (t < start + 1.0)
        rows.append(f"| {start:.0f} | {mpc['contact_n'][w].max():.1f} | {pid['contact_n'][w].max():.1f} |")
    end = t > 15.0
    for label, tr in (("MPC", mpc), ("PID", pid)):
        e13 = _deg(tr["theta13"] - tr["theta13_ref"])[end]
        e35 = _deg(tr["theta35"] - tr["theta35_ref"])[end]
        rows.append(f"| RMSE over the last second, {label} | θ13 {np.sqrt(np.mean(e13**2)):.2f} deg | θ35 {np.sqrt(np.mean(e35**2)):.2f} deg |")
    rows.append(f"| min θ13 after the last strike (MPC) | {_deg(mpc['theta13'][t > 13].min()):.1f} deg | |")
    return rows


def stiffness_steps() -> list[str]:
    rows = ["| θ35 model | push at (s) | θ35 bound N m/rad | θ35 deflection deg | θ13 deflection deg |", "|---|---|---|---|---|"]
    for label, sets in (("disturbance estimate (scenario)", []),
                        ("no disturbance model (thesis)", ['joints.theta35.controller.disturbance_model="none"'])):
        _, (tr, _) = run_arm_scenario(load_scenario("arm-stiffness-steps", sets))
        t = tr["t"]
        for t0, t1 in tr.disturbance_windows:
            w = (t >= t0) & (t < t1 + 0.5)
            k = tr["theta35_k_max"][w][0]
            rows.append(f"| {label} | {t0:.0f} | {k:.0f} | {np.abs(_deg(tr['theta35'] - tr['theta35_ref'])[w]).max():.1f} | "
                        f"{np.abs(_deg(tr['theta13'] - tr['theta13_ref'])[w]).max():.1f} |")
    return rows


def push_link3_bounds() -> list[str]:
    rows = ["| θ13 bound N m/rad | θ13 deflection under 9 N on link 3, deg |", "|---|---|"]
    for k in (1000.0, 50.0, 10.0, 5.0, 2.0, 1.0):
        m, _ = run_arm_scenario(load_scenario("arm-push-link3", [f"joints.theta13.controller.k_max_nm_per_rad={k}"]))
        rows.append(f"| {k:g} | {m['joints']['theta13']['max_deflection_deg']:.1f} |")
    return rows


def theta13_bound() -> list[str]:
    """Fig. 62: θ13 at 40 N m/rad vs unbounded; θ35 held until 10 s, then moving, vs held throughout."""
    rows = ["| arm-theta13-bound variant | θ13 RMSE 1-10 s deg | θ13 RMSE 10.5-20 s deg | θ35 range 1-10 s / 10.5-20 s deg |",
            "|---|---|---|---|"]
    for label, sets in (("40 N m/rad, θ35 moves from 10 s (scenario)", []),
                        ("unbounded θ13 (1000 N m/rad)", ["joints.theta13.controller.k_max_nm_per_rad=1000"]),
                        ("40 N m/rad, θ35 held throughout", ["joints.theta35.reference.amplitude_deg=0"])):
        _, (tr, _) = run_arm_scenario(load_scenario("arm-theta13-bound", sets))
        t, e13, th35 = tr["t"], _deg(tr["theta13"] - tr["theta13_ref"]), _deg(tr["theta35"])
        before, after = (t > 1) & (t < 10), t > 10.5
        rows.append(f"| {label} | {np.sqrt(np.mean(e13[before] ** 2)):.3f} | {np.sqrt(np.mean(e13[after] ** 2)):.3f} | "
                    f"{np.ptp(th35[before]):.1f} / {np.ptp(th35[after]):.1f} |")
    return rows


def options() -> list[str]:
    rows = ["| arm-track variant | θ13 RMSE deg | θ35 RMSE deg | wall s (20 s run) |", "|---|---|---|---|"]
    variants = {
        "constant model, gravity feedforward (default)": [],
        "LTV: inertia re-linearised every 0.1 s": ["joints.theta13.model_update_s=0.1", "joints.theta35.model_update_s=0.1"],
        "cross-joint feedforward (eq. 105 f_e terms)": ['joints.theta13.feedforward="full"', 'joints.theta35.feedforward="full"'],
        "no feedforward (integral action holds gravity)": ['joints.theta13.feedforward="none"', 'joints.theta35.feedforward="none"'],
        "disturbance model on both joints": ['joints.theta13.controller.disturbance_model="estimate"', 'joints.theta35.controller.disturbance_model="estimate"'],
        "MPC v2 (admittance over the horizon)": ['joints.theta13.controller="mpc-v2"', 'joints.theta35.controller="mpc-v2"'],
    }
    for label, sets in variants.items():
        m, _ = run_arm_scenario(load_scenario("arm-track", sets))
        rows.append(f"| {label} | {m['joints']['theta13']['rmse_deg']:.3f} | {m['joints']['theta35']['rmse_deg']:.3f} | {m['timings']['wall_s']:.1f} |")
    return rows


def main() -> None:
    for title, fn in (("Scenarios", scenario_table), ("Strikes", strikes),
                      ("Stiffness steps on θ35 (Fig. 61)", stiffness_steps),
                      ("Bound on θ13 vs deflection (Fig. 56)", push_link3_bounds),
                      ("Bound on θ13 while θ35 starts moving (Fig. 62)", theta13_bound),
                      ("Control options", options)):
        print(f"### {title}\n")
        print("\n".join(fn()))
        print()


if __name__ == "__main__":
    main()
