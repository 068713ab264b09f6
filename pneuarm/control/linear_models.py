"""Linear models for MPC: exact ZOH discretisation and the tracking model in velocity form.

The continuous plant the MPCs design on is the force-loop-closed actuator
(:func:`pneuarm.plants.force_loop_model.force_loop_model`, eqs. 60-61); here it is
discretised (eqs. 62-64) and augmented with the integral error and the previous input
(eqs. 73-74).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla


def zoh_discretize(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation by the augmented matrix exponential (§5.3.1, eqs. 62-64).

    Parameters
    ----------
    a, b : continuous-time state and input matrices (n x n, n x m).
    dt_s : sampling period, s.

    Returns
    -------
    G, H : discrete ``x_{k+1} = G x_k + H u_k`` (eq. 64).
    """
    a = np.atleast_2d(np.asarray(a, float))
    b = np.asarray(b, float).reshape(a.shape[0], -1)
    if not dt_s > 0.0:
        raise ValueError(f"dt_s = {dt_s!r}: must be > 0 s")
    n, m = b.shape
    phi = np.zeros((n + m, n + m))  # eq. 62
    phi[:n, :n] = a
    phi[:n, n:] = b
    big = sla.expm(phi * dt_s)  # eq. 63
    return big[:n, :n], big[:n, n:]




@dataclass(frozen=True)
class TrackingModel:
    """Discrete tracking model in velocity form with integral error (§5.3.5.2, eqs. 73-74).

    Augmented state ``z = [x (n), e_I, u_prev]`` with ``e_I`` the integral of the tracking error
    ``r - C_pos x`` (§5.3.3, eq. 66) and ``u_prev`` the input applied at the previous step; the
    decision is ``v = Δu``, so the input applied at step k is ``u_k = u_prev,k + v_k``:

        x_{k+1}    = G x_k + H (u_prev,k + v_k) + E_d D_k
        e_I,{k+1}  = e_I,k + dt (r_k - C_pos x_k)
        u_prev,k+1 = u_prev,k + v_k

    (eq. 74 as printed, ``H_hat = [0; 1]``, delays the input one period; this form applies Δu
    within the period, as the continuous-rate model of the App. B.2 script does.)
    """

    a: np.ndarray  # nz x nz
    b: np.ndarray  # nz x 1 (effect of v)
    e_ref: np.ndarray  # nz: offset per unit reference (dt in the e_I row)
    e_dist: np.ndarray  # nz x nd: offset per unit disturbance force D_k
    dt_s: float
    n_plant: int
    pos_index: int = 0

    @property
    def nz(self) -> int:
        return self.a.shape[0]

    @property
    def i_int(self) -> int:
        """Index of the integral-error state."""
        return self.n_plant

    @property
    def i_u(self) -> int:
        """Index of the previous-input state."""
        return self.n_plant + 1


def tracking_model(a_c: np.ndarray, b_c: np.ndarray, e_c: np.ndarray, dt_s: float,
                   pos_index: int = 0) -> TrackingModel:
    """Discretise (eqs. 62-64) and augment (eqs. 73-74) a continuous plant for tracking MPC."""
    g, h = zoh_discretize(a_c, b_c, dt_s)
    _, hd = zoh_discretize(a_c, e_c, dt_s)
    n = g.shape[0]
    nz = n + 2
    a = np.zeros((nz, nz))
    a[:n, :n] = g
    a[:n, n + 1] = h[:, 0]
    a[n, :n] = -dt_s * np.eye(n)[pos_index]
    a[n, n] = 1.0
    a[n + 1, n + 1] = 1.0
    b = np.zeros((nz, 1))
    b[:n, 0] = h[:, 0]
    b[n + 1, 0] = 1.0
    e_ref = np.zeros(nz)
    e_ref[n] = dt_s
    e_dist = np.zeros((nz, hd.shape[1]))
    e_dist[:n] = hd
    return TrackingModel(a=a, b=b, e_ref=e_ref, e_dist=e_dist, dt_s=dt_s, n_plant=n,
                         pos_index=pos_index)


