"""Physical bounds of the arm's observations, derived from the model: the joint speeds the
actuators can reach and the workspace of the end effector.

Both are evaluated on a grid over the two joint ranges (``GRID_POINTS`` per joint) with the
full arm model's dynamics (``pneuarm.plants.arm.dynamics.FullArmDynamics``, App. D.3).

Joint speed bound. The work the two cylinders and gravity can do while each joint sweeps its
whole range once is at most E = sum_k (τ_k + g_k) Δθ_k (τ_k: the largest torque cylinder k
exerts, the chamber pressure extremes through its largest moment arm, eq. 106; g_k: the
largest gravity torque on joint k; Δθ_k: its range). Starting at rest without friction that
is the most kinetic energy ½ θ̇ᵀ M(θ) θ̇ the arm can have, and of all velocities with that
energy joint j's is largest at ω_j = sqrt(2 E (M⁻¹)_jj), taken at the configuration where
(M⁻¹)_jj is largest (the coupling lets one cylinder's work speed up the other joint: the
distal joint's bound counts both). Friction and the end stops only lower the speeds; pushes
and strikes add work from outside. Random full-range voltage steps with 20 N random pushes
stay within 0.6 of it (tests/test_gym_env.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

GRID_POINTS = 31  # per joint: the grid of the bounds (1 mrad-scale steps on a ~1 rad range)


class Workspace(NamedTuple):
    """The end effector's reachable set over the joint ranges (world frame, m)."""

    lo_m: np.ndarray  # the smallest x, y, z
    hi_m: np.ndarray  # the largest
    diameter_m: float  # the largest distance between two reachable points


def joint_grid(ranges: tuple[tuple[float, float], ...], n: int = GRID_POINTS) -> np.ndarray:
    """(n * n, 2) joint angles covering the two ranges, rad."""
    a, b = (np.linspace(lo, hi, n) for lo, hi in ranges)
    return np.stack(np.meshgrid(a, b, indexing="ij"), axis=-1).reshape(-1, 2)


def joint_speed_bounds(dynamics, ranges: tuple[tuple[float, float], ...],
                       torque_max_nm: np.ndarray) -> np.ndarray:
    """ω_j = sqrt(2 E max (M⁻¹)_jj), E = sum_k (τ_k + g_k) Δθ_k, per joint (rad/s); see the
    module docstring."""
    grid = joint_grid(ranges)
    inv_diag = np.array([np.diag(np.linalg.inv(dynamics.mass_matrix(q))) for q in grid]).max(axis=0)
    gravity = np.abs(np.array([dynamics.gravity(q) for q in grid])).max(axis=0)
    span = np.array([hi - lo for lo, hi in ranges])
    work = float(np.sum((np.asarray(torque_max_nm, float) + gravity) * span))
    return np.sqrt(2.0 * work * inv_diag)


def workspace(dynamics, ranges: tuple[tuple[float, float], ...], site: str = "end_effector") -> Workspace:
    """The reachable set of ``site``: its bounding box and diameter over the joint grid."""
    pts = np.array([dynamics.site_position(q, site) for q in joint_grid(ranges)])
    diameter = 0.0
    for k in range(0, len(pts), 256):  # pairwise distances in blocks (memory)
        d = np.linalg.norm(pts[k:k + 256, None, :] - pts[None, :, :], axis=-1)
        diameter = max(diameter, float(d.max()))
    return Workspace(pts.min(axis=0), pts.max(axis=0), diameter)


def cube_about(ws: Workspace) -> tuple[np.ndarray, np.ndarray]:
    """A cube about the workspace's box as wide as its widest side (m): normalised target
    coordinates in it keep distances isotropic, and a flat dimension (the arm's plane) gets a
    finite width."""
    centre = 0.5 * (ws.lo_m + ws.hi_m)
    half = 0.5 * float(np.max(ws.hi_m - ws.lo_m))
    return centre - half, centre + half
