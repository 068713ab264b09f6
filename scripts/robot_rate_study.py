"""When a joint controller chatters on a custom robot: the force reference's sign flips per
step against the joint's inertia and the controller's rate (docs/your_robot.md, "Controller
rate and inertia").

    python scripts/robot_rate_study.py [OUT.json]      # about 10 min on one core

The pendulum of ``models/pendulum.xml`` without gravity and with its arm's inertia set by an
``<inertial>`` (so the joint's load is its inertia only), driven by its 27 mm cylinder, runs a
3 s scenario: a 20 deg minimum-jerk move from -10 deg (0.2-1.2 s), then a hold at 10 deg. Per
run, over the hold (1.5-3 s) at the controller's steps: the share of steps whose piston force
reference has the other sign than the step before (``flips``), the force reference's RMS (N;
holding still without gravity needs none beyond the seal friction) and the position error's
RMS (deg). A run is *unsuited* when that force exceeds ``FORCE_RMS_N`` or that error
``HOLD_ERROR_DEG``; it *chatters* when, besides, the force flips on ``CHATTER_FLIPS`` of the
steps. The grid: three controllers (the docs' MPC, the MPC's defaults, the docs' joint PID) x
four rates x nine inertias; then, at 100 Hz, the docs' MPC with one setting changed at a time.
Prints the markdown tables of docs/your_robot.md and, per rate and variant, the inertias
between which the MPC turns unsuited.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from pneuarm.plants.custom.report import MPC_MIN_INERTIA_COEFF

ROOT = Path(__file__).resolve().parents[1]
INERTIAS = (1e-4, 1.7e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3)  # kg m^2
RATES = (100, 200, 500, 1000)  # Hz
MPC_EXAMPLE = {  # joint units (N m, rad): the MPC of scenarios/pendulum-lift.toml
    "name": "mpc-v1", "k_max_n_per_m": 1000.0, "b_max_ns_per_m": 3.0, "f_max_n": 10.0, "du_max_n": 0.5,
    "kf_sigma_x_m": 1e-4, "kf_sigma_f_n": 0.05, "kf_sigma_u_n": 0.05, "kf_sigma_d_n_per_s": 50.0,
    "integral_clamp_m_s": 0.05}
CONTROLLERS = {
    "mpc-example": MPC_EXAMPLE,
    "mpc-default": {"name": "mpc-v1"},  # every MPCParams default
    "pid-example": {"name": "pid", "kp_n_per_m": 60.0, "ki_n_per_m_s": 150.0, "kd_ns_per_m": 3.0,
                    "force_limit_n": 10.0},  # tests/test_custom_plant.py's joint PID of the pendulum
}
SENSITIVITY_INERTIAS = (4e-3, 7e-3, 0.012, 0.02, 0.035, 0.06)
VARIANTS = {  # name: (MPC overrides, actuator-table overrides) at 100 Hz
    "as in the docs": ({}, {}),
    "bore 16 mm": ({}, {"cylinder": {"bore_m": 0.016}}),
    "bore 40 mm": ({}, {"cylinder": {"bore_m": 0.040}}),
    "seal friction x 0.25": ({}, {"friction": {"f_static_n": 1.325, "f_coulomb_n": 1.325}}),
    "du_max_n 2": ({"du_max_n": 2.0}, {}),
    "b_max 1": ({"b_max_ns_per_m": 1.0}, {}),
    "b_max 10": ({"b_max_ns_per_m": 10.0}, {}),
    "kf_sigma_d 5": ({"kf_sigma_d_n_per_s": 5.0}, {}),
    "kf_sigma_d 500": ({"kf_sigma_d_n_per_s": 500.0}, {}),
    "k_max 100": ({"k_max_n_per_m": 100.0}, {}),
    "k_max 10000": ({"k_max_n_per_m": 10000.0}, {}),
    "omega_n x 0.5": ({"omega_n_rad_s": math.pi * 45.0}, {}),
    "omega_n x 2": ({"omega_n_rad_s": 4 * math.pi * 45.0}, {}),
}
HOLD_S = (1.5, 3.0)
FORCE_RMS_N = 1.0  # a fifth of the seal's 5.3 N breakaway force
HOLD_ERROR_DEG = 0.05
CHATTER_FLIPS = 0.9


def _model(j_kg_m2: float) -> str:
    text = (ROOT / "models" / "pendulum.xml").read_text()
    text = text.replace('gravity="0 0 -9.81"', 'gravity="0 0 0"')
    return text.replace('<joint name="shoulder"',
                        f'<inertial pos="0 0 0" mass="1" diaginertia="{j_kg_m2:g} {j_kg_m2:g} {j_kg_m2:g}"/>\n'
                        '        <joint name="shoulder"')


def _table(actuator: dict) -> str:
    text = (ROOT / "models" / "pendulum_actuators.toml").read_text()
    extra = "".join(f"[defaults.actuator.{group}]\n" + "".join(f"{k} = {v}\n" for k, v in fields.items())
                    for group, fields in actuator.items() if group != "cylinder")
    if "cylinder" in actuator:
        text = text.replace("bore_m = 0.027", f"bore_m = {actuator['cylinder']['bore_m']}")
    return text.replace("[links]", extra + "[links]")


def _scenario(ctrl: dict, rate_hz: float) -> str:
    lines = [f"{k} = {json.dumps(v)}" for k, v in ctrl.items()]
    lines.append(f"rate_hz = {float(rate_hz)}")
    return ("duration_s = 3.0\nseed = 0\n[plant]\nname = \"custom\"\nmodel = \"m.xml\"\nactuators = \"t.toml\"\n"
            "[joints.shoulder.controller]\n" + "\n".join(lines)
            + "\n[joints.shoulder.reference]\nkind = \"move\"\nfrom_deg = -10.0\nto_deg = 10.0\n"
              "t0_s = 0.2\nduration_s = 1.0\n")


def run_one(folder: Path, j: float, ctrl: dict, rate: float, actuator: dict | None = None) -> dict:
    """One run's numbers over the hold (see the module docstring)."""
    from pneuarm.scenarios.run import simulate_scenario
    from pneuarm.scenarios.schema import load_scenario

    (folder / "m.xml").write_text(_model(j))
    (folder / "t.toml").write_text(_table(actuator or {}))
    (folder / "s.toml").write_text(_scenario(ctrl, rate))
    try:
        _, trace, _ = simulate_scenario(load_scenario(folder / "s.toml"))
    except ValueError as exc:  # a run that diverges is unsuited too
        return {"error": str(exc).splitlines()[0][:100], "unsuited": True, "chatters": False}
    t = trace["t"]
    div = round(1000 / rate)
    steps = np.flatnonzero((np.arange(len(t)) % div == 0) & (t >= HOLD_S[0]) & (t < HOLD_S[1]))
    f = trace["shoulder_f_ref"][steps]
    flips = float(np.mean(np.sign(f[1:]) * np.sign(f[:-1]) < 0))
    hold = (t >= HOLD_S[0]) & (t < HOLD_S[1])
    err = np.degrees(trace["shoulder"] - trace["shoulder_ref"])[hold]
    row = {"flips": flips, "f_ref_rms_n": float(np.sqrt(np.mean(f**2))),
           "hold_rms_deg": float(np.sqrt(np.mean(err**2)))}
    row["unsuited"] = row["f_ref_rms_n"] > FORCE_RMS_N or row["hold_rms_deg"] > HOLD_ERROR_DEG
    row["chatters"] = row["unsuited"] and flips >= CHATTER_FLIPS
    return row


def _cell(r: dict) -> str:
    if "error" in r:
        return "diverges"
    text = f"{r['flips']:.2f} / {r['f_ref_rms_n']:.2g} / {r['hold_rms_deg']:.2g}"
    return f"**{text}**" if r["unsuited"] else text


def markdown(rows: list[dict]) -> str:
    """The grid as one table per controller (rows: inertia, columns: rate); unsuited in bold."""
    out = []
    for name in CONTROLLERS:
        out.append(f"\n{name}: flips per step / force reference RMS (N) / hold error RMS (deg)\n")
        out.append("| inertia (kg m²) | " + " | ".join(f"{r} Hz" for r in RATES) + " |")
        out.append("|---|" + "---|" * len(RATES))
        for j in INERTIAS:
            cells = [_cell(next(r for r in rows if r["controller"] == name and r["rate_hz"] == rate
                                and r["inertia_kg_m2"] == j)) for rate in RATES]
            out.append(f"| {j:g} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def boundary(rows: list[dict]) -> tuple[float, float]:
    """(largest unsuited inertia, smallest suited inertia above it) of one rate's runs."""
    rows = sorted(rows, key=lambda r: r["inertia_kg_m2"])
    bad = [r["inertia_kg_m2"] for r in rows if r["unsuited"]]
    worst = max(bad) if bad else 0.0
    good = [r["inertia_kg_m2"] for r in rows if r["inertia_kg_m2"] > worst]
    return worst, min(good) if good else math.inf


def main(argv: list[str]) -> int:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, ctrl in CONTROLLERS.items():
            for rate in RATES:
                for j in INERTIAS:
                    rows.append({"controller": name, "rate_hz": rate, "inertia_kg_m2": j,
                                 **run_one(folder, j, ctrl, rate)})
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        for variant, (mpc, actuator) in VARIANTS.items():
            for j in SENSITIVITY_INERTIAS:
                rows.append({"controller": "mpc-example", "variant": variant, "rate_hz": 100, "inertia_kg_m2": j,
                             **run_one(folder, j, {**MPC_EXAMPLE, **mpc}, 100, actuator)})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(markdown([r for r in rows if "variant" not in r]))
    print(f"\nthe docs' MPC: unsuited below J_min = {MPC_MIN_INERTIA_COEFF:g} kg m^2 s^-1.5 x T^1.5")
    print("| rate | largest unsuited J | smallest suited J | J_min |\n|---|---|---|---|")
    for rate in RATES:
        lo, hi = boundary([r for r in rows if r["controller"] == "mpc-example" and "variant" not in r
                           and r["rate_hz"] == rate])
        print(f"| {rate} Hz | {lo:g} | {hi:g} | {MPC_MIN_INERTIA_COEFF * (1 / rate) ** 1.5:.2g} |")
    print("\nat 100 Hz, one setting changed\n| variant | largest unsuited J | smallest suited J above it |\n|---|---|---|")
    for variant in VARIANTS:
        lo, hi = boundary([r for r in rows if r.get("variant") == variant])
        print(f"| {variant} | {lo:g} | {hi:g} |")
    if argv:
        Path(argv[0]).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
