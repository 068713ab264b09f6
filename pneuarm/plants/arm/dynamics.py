"""Arm dynamics for controllers, computed with Pinocchio (§6.2.3, App. D.3-D.4).

Two models with one interface, both in the joint angles θ = (θ13, θ35) (rad):

- :class:`FullArmDynamics` (App. D.3): the closed chain with barrels and pistons. Pinocchio
  reads the open tree from the same MJCF that MuJoCo runs (six joints: θ13, θ35, φ12, s1,
  φ34, s2), and the loops are eliminated with the kinematic maps q = g(θ) of App. D.1:
  with G = ∂g/∂θ and the bias acceleration ġ = (∂²g/∂θ²) θ̇²,

      M(θ) = Gᵀ M_tree G,   c(θ, θ̇) = Gᵀ (M_tree ġ + C_tree q̇),   g(θ) = Gᵀ g_tree,

  i.e. Lagrange's equations of the constrained system (eq. 177) in the independent
  coordinates, the same equations the thesis derives symbolically (App. D.3.1).
- :class:`SimplifiedArmDynamics` (App. D.4.1): a double pendulum of the lumped link 3
  (m3 = 1.09 kg, I_G3 = 0.0038, (I3)_A = 0.0129 kg m²) and link 5, forced by joint torques
  (eqs. 209-222), with the simplified moment arms of eqs. 101-102.

Both satisfy M(θ) θ̈ + c(θ, θ̇) + g(θ) = Q, with the generalised forces Q from the piston
forces F1, F2 (N, + extends) and a force F3 at the end point C (N, world frame) by virtual work.
:func:`joint_linearisation` gives the per-joint model of the MPC (§6.3, eq. 105).

One deviation from the thesis: eq. 210 writes Q1 = Γ1 + Γ2, as if the second torque acted on
link 5 from the ground; the cylinder of joint 2 acts between links 3 and 5, so here
Q = (τ13, τ35) exactly as the full model's virtual work gives (∂d2/∂θ13 = 0).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.model import ARM_JOINTS, TREE_JOINTS, base_quat, build_arm_mjcf
from pneuarm.plants.arm.params import ArmParams, default_arm_params

__all__ = ["FullArmDynamics", "JointLinearisation", "SimplifiedArmDynamics",
           "joint_linearisation", "linearisation_grid"]


def _theta(theta) -> np.ndarray:
    th = np.asarray(theta, dtype=float).reshape(-1)
    if th.shape != (2,) or not np.all(np.isfinite(th)):
        raise ValueError(f"theta = {theta!r}: must be two finite angles (theta13, theta35) rad")
    return th


class _ArmDynamicsBase:
    """Shared interface: M(θ) θ̈ + c(θ, θ̇) + g(θ) = Q(θ, F_piston, F3)."""

    p: ArmParams

    def mass_matrix(self, theta) -> np.ndarray:
        """M(θ) (2x2, kg m²)."""
        raise NotImplementedError

    def bias(self, theta, theta_dot) -> np.ndarray:
        """c(θ, θ̇) + g(θ) (N m)."""
        raise NotImplementedError

    def gravity(self, theta) -> np.ndarray:
        """g(θ) (N m): generalised gravity force, the torque the actuators must supply."""
        return self.bias(theta, np.zeros(2))

    def coriolis(self, theta, theta_dot) -> np.ndarray:
        """c(θ, θ̇) (N m): Coriolis and centrifugal terms (quadratic in θ̇)."""
        return self.bias(theta, theta_dot) - self.gravity(theta)

    def piston_moment_arms(self, theta) -> np.ndarray:
        """(∂s1/∂θ13, ∂s2/∂θ35) (m/rad) used to map piston forces to joint torques."""
        raise NotImplementedError

    def end_effector_jacobian(self, theta) -> np.ndarray:
        """∂x_C/∂θ (3x2, m/rad): world-frame Jacobian of the end point C."""
        raise NotImplementedError

    def generalized_force(self, theta, f_piston_n=(0.0, 0.0), f_ee_n=(0.0, 0.0, 0.0)
                          ) -> np.ndarray:
        """Q (N m) of piston forces (F1, F2) and an end-point force F3 (world x, y, z), by
        virtual work (App. D.3: δW = F1 δd1 + F2 δd2 + F3·δr_C)."""
        f_piston_n = np.asarray(f_piston_n, dtype=float).reshape(2)
        f_ee_n = np.asarray(f_ee_n, dtype=float).reshape(3)
        q = self.piston_moment_arms(theta) * f_piston_n
        return q + self.end_effector_jacobian(theta).T @ f_ee_n

    def forward_dynamics(self, theta, theta_dot, f_piston_n=(0.0, 0.0),
                         f_ee_n=(0.0, 0.0, 0.0)) -> np.ndarray:
        """θ̈ (rad/s²) = M⁻¹ (Q - c - g)."""
        rhs = self.generalized_force(theta, f_piston_n, f_ee_n) - self.bias(theta, theta_dot)
        return np.linalg.solve(self.mass_matrix(theta), rhs)

    def holding_forces(self, theta) -> np.ndarray:
        """Piston forces (N) that hold the arm still at θ against gravity: F_i = g_i / arm_i."""
        return self.gravity(theta) / self.piston_moment_arms(theta)


class FullArmDynamics(_ArmDynamicsBase):
    """Closed-chain Lagrangian model (App. D.3) from the MJCF tree and the kinematic maps."""

    def __init__(self, p: ArmParams | None = None) -> None:
        self.p = p or default_arm_params()
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "crr_arm.xml"
            path.write_text(build_arm_mjcf(self.p))
            self.model = pin.buildModelFromMJCF(str(path))
        _place_root(self.model, self.p)
        names = [self.model.names[i] for i in range(1, self.model.njoints)]
        if sorted(names) != sorted(TREE_JOINTS) or self.model.nq != len(TREE_JOINTS):
            raise RuntimeError(f"Pinocchio read joints {names} from the arm MJCF, expected "
                               f"{list(TREE_JOINTS)} (one tree rooted at the base)")
        self.data = self.model.createData()
        self._iq = {n: self.model.idx_qs[self.model.getJointId(n)] for n in TREE_JOINTS}
        self._iv = {n: self.model.idx_vs[self.model.getJointId(n)] for n in TREE_JOINTS}
        self._ee = self.model.getFrameId("end_effector")
        self._sites = {n: self.model.getFrameId(n) for n in ("push_link3", "push_link5",
                                                              "end_effector")}

    # -- the maps q = g(θ) --------------------------------------------------------------------
    def tree_state(self, theta, theta_dot=(0.0, 0.0), joints=None):
        """Tree coordinates of (θ, θ̇): q, q̇, G = ∂q/∂θ (6x2) and ġ = (∂²q/∂θ²) θ̇²
        (``joints``: the slider-crank solutions (joint1, joint2) at θ if already known)."""
        th = _theta(theta)
        thd = np.asarray(theta_dot, dtype=float).reshape(2)
        j1, j2 = joints or (geo.joint1(th[0], self.p), geo.joint2(th[1], self.p))
        n = self.model.nv
        q = np.zeros(self.model.nq)
        jac = np.zeros((n, 2))
        acc = np.zeros(n)
        rows = {"theta13": (th[0], 1.0, 0.0, 0), "theta35": (th[1], 1.0, 0.0, 1),
                "phi12": (j1.phi, j1.dphi, j1.ddphi, 0), "piston1": (j1.stroke, j1.dd, j1.ddd, 0),
                "phi34": (j2.phi, j2.dphi, j2.ddphi, 1), "piston2": (j2.stroke, j2.dd, j2.ddd, 1)}
        for name, (val, d1, d2, k) in rows.items():
            q[self._iq[name]] = val
            jac[self._iv[name], k] = d1
            acc[self._iv[name]] = d2 * thd[k] ** 2
        return q, jac @ thd, jac, acc

    def mass_matrix(self, theta) -> np.ndarray:
        q, _, jac, _ = self.tree_state(theta)
        m_tree = pin.crba(self.model, self.data, q)
        m_tree = np.triu(m_tree) + np.triu(m_tree, 1).T
        return jac.T @ m_tree @ jac

    def bias(self, theta, theta_dot) -> np.ndarray:
        q, qd, jac, acc = self.tree_state(theta, theta_dot)
        return jac.T @ pin.rnea(self.model, self.data, q, qd, acc)

    def gravity(self, theta) -> np.ndarray:
        q, _, jac, _ = self.tree_state(theta)
        return jac.T @ pin.computeGeneralizedGravity(self.model, self.data, q)

    def gravity_grid(self, theta13: np.ndarray, theta35: np.ndarray) -> np.ndarray:
        """g(θ) on the grid theta13 x theta35, (n13, n35, 2): each joint's slider crank is
        solved once per grid value (the maps are separable), not once per grid point."""
        j1s = [geo.joint1(a, self.p) for a in theta13]
        j2s = [geo.joint2(b, self.p) for b in theta35]
        out = np.empty((len(theta13), len(theta35), 2))
        for i, (a, j1) in enumerate(zip(theta13, j1s)):
            for k, (b, j2) in enumerate(zip(theta35, j2s)):
                q, _, jac, _ = self.tree_state((a, b), joints=(j1, j2))
                out[i, k] = jac.T @ pin.computeGeneralizedGravity(self.model, self.data, q)
        return out

    def piston_moment_arms(self, theta) -> np.ndarray:
        th = _theta(theta)
        return np.array([float(geo.moment_arm_1(th[0], self.p)),
                         float(geo.moment_arm_2(th[1], self.p))])

    def site_jacobian(self, theta, site: str) -> np.ndarray:
        """World-frame Jacobian ∂x/∂θ (3x2) of ``push_link3``, ``push_link5`` or ``end_effector``."""
        if site not in self._sites:
            raise ValueError(f"site = {site!r}: must be one of {sorted(self._sites)}")
        q, _, jac, _ = self.tree_state(theta)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        j6 = pin.getFrameJacobian(self.model, self.data, self._sites[site],
                                  pin.LOCAL_WORLD_ALIGNED)[:3]
        return j6 @ jac

    def end_effector_jacobian(self, theta) -> np.ndarray:
        return self.site_jacobian(theta, "end_effector")

    def site_position(self, theta, site: str = "end_effector") -> np.ndarray:
        """World position (m) of a site at θ."""
        if site not in self._sites:
            raise ValueError(f"site = {site!r}: must be one of {sorted(self._sites)}")
        q, _, _, _ = self.tree_state(theta)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._sites[site]].translation.copy()


class SimplifiedArmDynamics(_ArmDynamicsBase):
    """Double pendulum of App. D.4.1 in Pinocchio: lumped link 3 about A, link 5 about B.

    ``moment_arms`` selects how piston forces become torques: ``"simplified"`` (eqs. 101-102,
    what the thesis's controllers use) or ``"exact"`` (∂d/∂θ).
    """

    def __init__(self, p: ArmParams | None = None, moment_arms: str = "simplified") -> None:
        if moment_arms not in ("simplified", "exact"):
            raise ValueError(f"moment_arms = {moment_arms!r}: must be 'simplified' or 'exact'")
        self.p = p = p or default_arm_params()
        self.moment_arms = moment_arms
        model = pin.Model()
        model.gravity.linear = np.array([0.0, 0.0, -p.gravity_m_per_s2])
        j3 = model.addJoint(0, pin.JointModelRZ(), _base_placement(p), ARM_JOINTS[0])
        # lumped link 3: COM on the link axis at sqrt((I_A - I_G)/m) from A (App. D.4.1)
        model.appendBodyToJoint(j3, _planar_inertia(p.m3_lumped_kg,
                                                    [p.l_ag3_lumped_m, 0.0, 0.0],
                                                    p.i3_lumped_g3_kg_m2), pin.SE3.Identity())
        j5 = model.addJoint(j3, pin.JointModelRZ(),
                            pin.SE3(np.eye(3), np.array([p.l_ab_m, 0.0, 0.0])), ARM_JOINTS[1])
        model.appendBodyToJoint(j5, _planar_inertia(p.m5_kg, [p.l_bg5_x_m, p.l_bg5_y_m, 0.0],
                                                    p.i5_g5_kg_m2), pin.SE3.Identity())
        self._ee = model.addFrame(pin.Frame("end_effector", j5, pin.SE3(
            np.eye(3), np.array([p.l_bc_x_m, p.l_bc_y_m, 0.0])), pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()

    def mass_matrix(self, theta) -> np.ndarray:
        m = pin.crba(self.model, self.data, _theta(theta))
        return np.triu(m) + np.triu(m, 1).T

    def bias(self, theta, theta_dot) -> np.ndarray:
        return pin.nonLinearEffects(self.model, self.data, _theta(theta),
                                    np.asarray(theta_dot, dtype=float).reshape(2)).copy()

    def gravity(self, theta) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, _theta(theta)).copy()

    def piston_moment_arms(self, theta) -> np.ndarray:
        th = _theta(theta)
        if self.moment_arms == "exact":
            return np.array([float(geo.moment_arm_1(th[0], self.p)),
                             float(geo.moment_arm_2(th[1], self.p))])
        return np.array([float(geo.moment_arm_1_simplified(th[0], self.p)),
                         float(geo.moment_arm_2_simplified(th[1], self.p))])

    def end_effector_jacobian(self, theta) -> np.ndarray:
        q = _theta(theta)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self._ee,
                                    pin.LOCAL_WORLD_ALIGNED)[:3].copy()


def _base_placement(p: ArmParams) -> pin.SE3:
    qw, qx, qy, qz = base_quat(p)
    return pin.SE3(pin.Quaternion(qw, qx, qy, qz).toRotationMatrix(),
                   np.array([0.0, 0.0, p.base_height_m]))


def _place_root(model: pin.Model, p: ArmParams) -> None:
    """Apply the base body's world pose, which Pinocchio 4.1's MJCF reader drops for the root
    body (measured: its children's placements come out relative to the world)."""
    base = _base_placement(p)
    for i in range(1, model.njoints):
        if model.parents[i] == 0:
            model.jointPlacements[i] = base * model.jointPlacements[i]
    for frame in model.frames:
        if frame.parentJoint == 0 and frame.name != "universe":
            frame.placement = base * frame.placement


def _planar_inertia(mass: float, com, izz: float) -> pin.Inertia:
    """Inertia with the same out-of-plane convention as the MJCF (Ixx = 0.1 Izz, Iyy = Izz)."""
    return pin.Inertia(mass, np.asarray(com, dtype=float), np.diag([0.1 * izz, izz, izz]))


class JointLinearisation(NamedTuple):
    """Per-joint linear model of §6.3, eq. 105: I θ̈ = K θ + τ about an operating point."""

    inertia_kg_m2: float
    """I(x) = M_jj(θ): the joint's inertia with the other joint held (eq. 105)."""
    k_gravity_nm_per_rad: float
    """K(g, x) = -∂g_j/∂θ_j (N m/rad): > 0 destabilises, < 0 restores (eq. 105)."""
    gravity_torque_nm: float
    """g_j(θ) (N m): the torque needed to hold the operating point (feed-forward)."""

    @property
    def a21_per_s2(self) -> float:
        """K/I (1/s²): the (2, 1) entry of eq. 105's A matrix in θ̈ = (K θ + τ)/I."""
        return self.k_gravity_nm_per_rad / self.inertia_kg_m2


def joint_linearisation(dyn: _ArmDynamicsBase, theta, joint: int,
                        step_rad: float = 1e-6) -> JointLinearisation:
    """Linearise joint ``joint`` (1 = θ13, 2 = θ35) of ``dyn`` at θ (eq. 105)."""
    if joint not in (1, 2):
        raise ValueError(f"joint = {joint!r}: must be 1 (θ13) or 2 (θ35)")
    th = _theta(theta)
    k = joint - 1
    lo, hi = (geo.theta13_range if joint == 1 else geo.theta35_range)(dyn.p)
    a, b = th.copy(), th.copy()
    a[k] = max(th[k] - step_rad, lo)  # one-sided at the ends of the range
    b[k] = min(th[k] + step_rad, hi)
    dg = (dyn.gravity(b)[k] - dyn.gravity(a)[k]) / (b[k] - a[k])
    return JointLinearisation(float(dyn.mass_matrix(th)[k, k]), float(-dg),
                              float(dyn.gravity(th)[k]))


def linearisation_grid(dyn: _ArmDynamicsBase, n: int = 5) -> list[dict[str, float]]:
    """Eq. 105's I and K for both joints over an n x n grid of the workspace (degrees shown)."""
    if n < 2:
        raise ValueError(f"n = {n}: must be at least 2")
    r1, r2 = geo.theta13_range(dyn.p), geo.theta35_range(dyn.p)
    rows = []
    for t13 in np.linspace(*r1, n):
        for t35 in np.linspace(*r2, n):
            l1 = joint_linearisation(dyn, (t13, t35), 1)
            l2 = joint_linearisation(dyn, (t13, t35), 2)
            rows.append({"theta13_deg": float(np.degrees(t13)),
                         "theta35_deg": float(np.degrees(t35)),
                         "I13_kg_m2": l1.inertia_kg_m2, "K13_nm_per_rad": l1.k_gravity_nm_per_rad,
                         "I35_kg_m2": l2.inertia_kg_m2, "K35_nm_per_rad": l2.k_gravity_nm_per_rad})
    return rows
