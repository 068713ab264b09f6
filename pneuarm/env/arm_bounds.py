"""Physical bounds of the arm's observations, derived from the model: the joint speeds the
actuators can reach and the workspace of the end effector.

Both are evaluated on a grid over the two joint ranges (``GRID_POINTS`` per joint) with the
full arm model's dynamics (``pneuarm.plants.arm.dynamics.FullArmDynamics``, App. D.3).

Joint speed bound. Joint j starting at rest and accelerated across its whole range Δθ_j by
the largest torque its cylinder can exert (τ_j: the chamber pressure extremes through the
largest moment arm, eq. 106) and by the largest gravity torque on it (g_j), with no friction,
on the smallest inertia it has anywhere in the workspace (I_j = min M_jj), reaches at most
ω_j = sqrt(2 Δθ_j (τ_j + g_j) / I_j) (work = kinetic energy). Friction, the other joint's
share of the energy and the end stops only lower it; pushes and strikes add work from outside
and can exceed it (tests/test_gym_env.py measures random voltage steps with random pushes
against it).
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
    """ω_j = sqrt(2 Δθ_j (τ_j + g_j) / I_j) per joint (rad/s); see the module docstring."""
    grid = joint_grid(ranges)
    inertia = np.array([np.diag(dynamics.mass_matrix(q)) for q in grid]).min(axis=0)
    gravity = np.abs(np.array([dynamics.gravity(q) for q in grid])).max(axis=0)
    span = np.array([hi - lo for lo, hi in ranges])
    return np.sqrt(2.0 * span * (np.asarray(torque_max_nm, float) + gravity) / inertia)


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
