"""5th-order polynomial mass-flow map in (A_eq, P) and its local linearisation (§3.4.3).

eq. 19: mdot(A, P) = sum_{i+j<=5} c_ij A^i P^j, fitted by least squares to the exact orifice
flow (eqs. 1-7) of one chamber under the overlapped-valve assumption (A > 0 charges from
supply, A < 0 vents to exhaust). Variables are scaled to [-1, 1] x [0, 1] for conditioning.
eq. 20 uses the local linear form mdot = K1 A + K2 P (+ offset) from the polynomial's gradient.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pneuarm.pneumatics.cylinder import ActuatorConst
from pneuarm.pneumatics.orifice import orifice_mass_flow

ORDER = 5
EXPONENTS = tuple((i, j) for total in range(ORDER + 1) for j in range(total + 1)
                  for i in (total - j,))  # c00, c10, c01, c20, c11, c02, ... as in eq. 19


def exact_chamber_flow(area: np.ndarray, p: np.ndarray, c: ActuatorConst) -> np.ndarray:
    """Exact mass flow into a chamber at pressure p for signed area A (overlapped valve)."""
    area, p = np.broadcast_arrays(np.asarray(area, float), np.asarray(p, float))
    out = np.empty(area.shape)
    for idx in np.ndindex(area.shape):
        a = area[idx]
        port = c.p_s if a >= 0 else c.p_e
        out[idx] = orifice_mass_flow(abs(a), port, c.t_supply, p[idx], c.t_supply, c.k, c.r_gas, c.r_cr)
    return out


@dataclass(frozen=True)
class MassFlowPolynomial:
    """The fitted polynomial of eq. 19 with its scaling."""

    coeffs: np.ndarray  # in the order of EXPONENTS, for scaled variables
    a_scale: float  # A / a_scale in [-1, 1]
    p_scale: float  # P / p_scale in [0, 1]
    rms_error: float  # kg/s, over the fit grid
    max_error: float  # kg/s, over the fit grid
    max_flow: float  # kg/s, largest |mdot| on the grid (for relative errors)

    def _basis(self, a, p):
        a = np.asarray(a, float) / self.a_scale
        p = np.asarray(p, float) / self.p_scale
        return np.stack([a**i * p**j for i, j in EXPONENTS], axis=-1)

    def __call__(self, area, p):
        """mdot(A, P), kg/s (eq. 19)."""
        return self._basis(area, p) @ self.coeffs

    def linearise(self, area: float, p: float) -> tuple[float, float, float]:
        """(K1, K2, m0) with mdot ~ K1 A + K2 P + m0 near (area, p) (eq. 20)."""
        a_s, p_s = area / self.a_scale, p / self.p_scale
        k1 = sum(c * i * a_s ** (i - 1) * p_s**j for c, (i, j) in zip(self.coeffs, EXPONENTS) if i)
        k2 = sum(c * j * a_s**i * p_s ** (j - 1) for c, (i, j) in zip(self.coeffs, EXPONENTS) if j)
        k1, k2 = k1 / self.a_scale, k2 / self.p_scale
        m0 = float(self(area, p)) - k1 * area - k2 * p
        return float(k1), float(k2), m0


def fit_mass_flow(c: ActuatorConst, n_area: int = 61, n_p: int = 41) -> MassFlowPolynomial:
    """Least-squares fit of eq. 19 over A in [-a_max, a_max], P in [P_E, P_S]."""
    area = np.linspace(-c.a_max, c.a_max, n_area)
    p = np.linspace(c.p_e, c.p_s, n_p)
    aa, pp = np.meshgrid(area, p, indexing="ij")
    target = exact_chamber_flow(aa, pp, c).ravel()
    proto = MassFlowPolynomial(np.zeros(len(EXPONENTS)), c.a_max, c.p_s, 0.0, 0.0, 0.0)
    basis = proto._basis(aa.ravel(), pp.ravel())
    coeffs, *_ = np.linalg.lstsq(basis, target, rcond=None)
    err = basis @ coeffs - target
    return MassFlowPolynomial(coeffs, c.a_max, c.p_s, float(np.sqrt(np.mean(err**2))),
                              float(np.max(np.abs(err))), float(np.max(np.abs(target))))
