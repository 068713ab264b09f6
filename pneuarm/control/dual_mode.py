"""Dual mode (§5.3.5): the mode-2 LQ law, the terminal cost and the terminal-constraint horizons.

Beyond the horizon the MPC assumes the LQ law ``v = K z`` (eq. 68); its cost-to-go is the
terminal weight Q_bar (eqs. 69-70), and the constraints of the mode-2 closed loop are checked
over k_u, k_x further steps (eqs. 71-72), found by linear programs as the App. B.2 script does.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.optimize import linprog

# App. B.2: the box |x| <= x0 over which the terminal-horizon LPs search, on
# [pos vel F1 F2 xI u] (m, m/s, N, N/s, m s, N).
B2_LP_BOX = np.array([0.05, 1.0, 100.0, 1000.0, 10.0, 100.0])


def lqr_terminal(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Mode-2 LQ law ``v = K z`` and terminal weight Q_bar (§5.3.5.1, eqs. 68-70).

    Q_bar solves the DARE; it equals the solution of the Lyapunov equation of eq. 70 for the
    optimal K (checked in the tests). R may be zero if ``B' Q_bar B > 0`` (as in App. B.2).

    Returns
    -------
    K (m x n, sign convention u = K z), Q_bar (n x n).
    """
    r = np.atleast_2d(np.asarray(r, float))
    qbar = sla.solve_discrete_are(a, b, q, r)
    k = -np.linalg.solve(r + b.T @ qbar @ b, b.T @ qbar @ a)
    return k, 0.5 * (qbar + qbar.T)


def terminal_horizon(phi: np.ndarray, sel: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     box: np.ndarray, k_max: int = 10) -> tuple[int, list[np.ndarray]]:
    """Constraint-checking horizon of the mode-2 closed loop by linear programs (eqs. 71-72).

    Find the least k such that, for every x with ``|x| <= box`` that satisfies
    ``lo <= sel Phi^i x <= hi`` for i = 0..k-1, also ``lo <= sel Phi^k x <= hi`` (each row's
    max and min by one LP each, as the App. B.2 script does with ``linprog``).

    Returns
    -------
    k : the horizon (number of constrained mode-2 steps); ``k_max`` if not reached.
    extremes : per k tried, the array of (max, min) of each row.
    """
    sel = np.atleast_2d(sel)
    bounds = [(-b, b) for b in box]
    extremes = []
    for k in range(1, k_max + 1):
        a_ub = np.vstack([sel @ np.linalg.matrix_power(phi, i) for i in range(k)])
        b_hi = np.tile(hi, k)
        b_lo = np.tile(lo, k)
        rows = []
        ok = True
        for j in range(sel.shape[0]):
            f = sel[j] @ np.linalg.matrix_power(phi, k)
            res_max = linprog(-f, A_ub=np.vstack([a_ub, -a_ub]), b_ub=np.r_[b_hi, -b_lo],
                              bounds=bounds, method="highs")
            res_min = linprog(f, A_ub=np.vstack([a_ub, -a_ub]), b_ub=np.r_[b_hi, -b_lo],
                              bounds=bounds, method="highs")
            vmax, vmin = -res_max.fun, res_min.fun
            rows.append((vmax, vmin))
            tol = 1e-9 * max(1.0, abs(hi[j]), abs(lo[j]))
            ok &= bool(vmax <= hi[j] + tol and vmin >= lo[j] - tol)
        extremes.append(np.array(rows))
        if ok:
            return k, extremes
    return k_max, extremes

