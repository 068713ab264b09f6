"""Measured numbers of the arm model: ``python -m pneuarm.plants.arm.report`` (Markdown to stdout).

Loop closure in motion, map agreement, MuJoCo vs Pinocchio, simplified vs full model over the
workspace, ranges and moment arms. ``docs/arm.md`` quotes this output.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import FullArmDynamics, SimplifiedArmDynamics, joint_linearisation
from pneuarm.plants.arm.model import arm_model, arm_state, loop_residual_m, set_configuration
from pneuarm.plants.arm.params import ArmParams, default_arm_params


def closure_run(p: ArmParams, seconds: float = 2.0) -> dict[str, float]:
    """Sinusoidal piston forces about the holding forces: worst loop and map errors."""
    m = arm_model(p)
    d = mujoco.MjData(m)
    th0 = (0.7, -2.0)
    f0 = FullArmDynamics(p).holding_forces(th0)
    set_configuration(m, d, *th0, p)
    worst_loop = worst_s = worst_th = 0.0
    for k in range(int(round(seconds / m.opt.timestep))):
        t = k * m.opt.timestep
        d.ctrl[:] = f0 + np.array([25.0 * np.sin(2 * np.pi * 1.5 * t),
                                   6.0 * np.sin(2 * np.pi * 2.5 * t)])
        mujoco.mj_step(m, d)
        worst_loop = max(worst_loop, loop_residual_m(m, d))
        s = arm_state(m, d)
        if 0 <= s["piston1"] <= p.cylinder1.stroke_m and 0 <= s["piston2"] <= p.cylinder2.stroke_m:
            worst_s = max(worst_s, abs(geo.stroke_from_theta13(s["theta13"], p) - s["piston1"]),
                          abs(geo.stroke_from_theta35(s["theta35"], p) - s["piston2"]))
            worst_th = max(worst_th,
                           abs(geo.theta13_from_stroke(s["piston1"], p) - s["theta13"]),
                           abs(geo.theta35_from_stroke(s["piston2"], p) - s["theta35"]))
    return {"loop_m": worst_loop, "stroke_m": worst_s, "theta_rad": worst_th}


def cross_engine(p: ArmParams, seed: int = 0) -> float:
    """Worst relative difference of joint accelerations, MuJoCo vs full Pinocchio model."""
    m = arm_model(p)
    d = mujoco.MjData(m)
    full = FullArmDynamics(p)
    rng = np.random.default_rng(seed)
    r13, r35 = geo.theta13_range(p), geo.theta35_range(p)
    dofs = [m.joint(n).dofadr[0] for n in ("theta13", "theta35")]
    worst = 0.0
    for t13 in np.linspace(r13[0] + 0.02, r13[1] - 0.02, 5):
        for t35 in np.linspace(r35[0] + 0.02, r35[1] - 0.02, 5):
            thd = rng.normal(0.0, 2.0, 2)
            f = rng.uniform(-150.0, 150.0, 2)
            set_configuration(m, d, t13, t35, p, *thd)
            d.ctrl[:] = f
            mujoco.mj_forward(m, d)
            a_pin = full.forward_dynamics((t13, t35), thd, f)
            worst = max(worst, float(np.linalg.norm(d.qacc[dofs] - a_pin) / np.linalg.norm(a_pin)))
    return worst


def main() -> None:
    """Print the report."""
    p = default_arm_params()
    full, simp = FullArmDynamics(p), SimplifiedArmDynamics(p)
    r13, r35 = geo.theta13_range(p), geo.theta35_range(p)
    t13 = np.linspace(*r13, 401)
    t35 = np.linspace(*r35, 401)
    a1, a2 = np.abs(geo.moment_arm_1(t13, p)), np.abs(geo.moment_arm_2(t35, p))
    print("## Ranges and moment arms\n")
    print(f"- θ13: {np.degrees(r13[0]):.2f}° – {np.degrees(r13[1]):.2f}° over s1 = 0 – "
          f"{p.cylinder1.stroke_m * 1e3:.2f} mm; |∂s1/∂θ13| {a1.min() * 1e3:.1f} – "
          f"{a1.max() * 1e3:.1f} mm (eq. 101: {np.abs(geo.moment_arm_1_simplified(t13, p)).min() * 1e3:.1f}"
          f" – {np.abs(geo.moment_arm_1_simplified(t13, p)).max() * 1e3:.1f} mm)")
    print(f"- θ35: {np.degrees(r35[0]):.2f}° – {np.degrees(r35[1]):.2f}° over s2 = 0 – "
          f"{p.cylinder2.stroke_m * 1e3:.2f} mm; |∂s2/∂θ35| {a2.min() * 1e3:.1f} – "
          f"{a2.max() * 1e3:.1f} mm (eq. 102: {np.abs(geo.moment_arm_2_simplified(t35, p)).min() * 1e3:.1f}"
          f" – {np.abs(geo.moment_arm_2_simplified(t35, p)).max() * 1e3:.1f} mm)")
    run = closure_run(p)
    print("\n## MuJoCo loop closure (2 s, piston forces = holding + sines)\n")
    print(f"- worst loop-closure distance: {run['loop_m']:.2e} m")
    print(f"- worst |s_measured - s(θ_measured)|: {run['stroke_m']:.2e} m; "
          f"worst |θ_measured - θ(s_measured)|: {run['theta_rad']:.2e} rad")
    print(f"\n## MuJoCo vs Pinocchio (full)\n\n- worst relative joint-acceleration difference "
          f"over 25 states with random velocities and piston forces: {cross_engine(p):.2e}")
    print("\n## Simplified (App. D.4.1) vs full (App. D.3) model\n")
    print("| θ13 (°) | θ35 (°) | M11 full | M11 simp | M22 full | M22 simp | M12 full | M12 simp "
          "| g13 full | g13 simp | g35 full | g35 simp | K13 full | K13 simp | K35 full | K35 simp |")
    print("|" + "---|" * 16)
    for a in np.linspace(*r13, 3):
        for b in np.linspace(*r35, 3):
            th = (a, b)
            mf, ms = full.mass_matrix(th), simp.mass_matrix(th)
            gf, gs = full.gravity(th), simp.gravity(th)
            kf = [joint_linearisation(full, th, j).k_gravity_nm_per_rad for j in (1, 2)]
            ks = [joint_linearisation(simp, th, j).k_gravity_nm_per_rad for j in (1, 2)]
            print(f"| {np.degrees(a):.1f} | {np.degrees(b):.1f} | {mf[0, 0]:.4f} | {ms[0, 0]:.4f} "
                  f"| {mf[1, 1]:.4f} | {ms[1, 1]:.4f} | {mf[0, 1]:.4f} | {ms[0, 1]:.4f} "
                  f"| {gf[0]:.3f} | {gs[0]:.3f} | {gf[1]:.3f} | {gs[1]:.3f} "
                  f"| {kf[0]:.3f} | {ks[0]:.3f} | {kf[1]:.3f} | {ks[1]:.3f} |")
    print("\nUnits: M in kg m², g (generalised gravity, the holding torque) in N m, K = -∂g/∂θ "
          "in N m/rad (eq. 105).")


if __name__ == "__main__":
    main()
