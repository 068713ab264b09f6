"""The force-loop-closed actuator as a linear model (§5.3.1, eqs. 60-61): what the MPC designs
on (pneuarm.control.linear_models, its Kalman filter) and what the model plant simulates
(pneuarm.plants.model)."""

from __future__ import annotations

import math

import numpy as np

FORCE_LOOP_OMEGA_N_RAD_S = 2.0 * math.pi * 45.0  # App. B.2: wf = 2*pi*45
FORCE_LOOP_ZETA = 0.5  # App. B.2: zf = 0.5


def force_loop_model(mass_kg: float, omega_n_rad_s: float, zeta: float,
                     stiffness_n_per_m: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous model of the force-loop-closed actuator (§5.3.1, eqs. 60-61).

    State ``[x1 (m), x2 (m/s), F1 (N), F2 (N/s)]``, input the force reference F_d (N). The third
    matrix maps a force disturbance (friction, N, the D term of eq. 60) into the velocity row.
    ``stiffness_n_per_m`` adds a load stiffness x_ddot = (K x + F)/m: the gravity stiffness
    K(g, x) of an arm joint's angular model (§6.3.1, eq. 105), in joint units (N m/rad).

    Returns
    -------
    A (4x4), B (4x1), E (4x1).
    """
    for name, val in (("mass_kg", mass_kg), ("omega_n_rad_s", omega_n_rad_s)):
        if not val > 0.0:
            raise ValueError(f"{name} = {val!r}: must be > 0")
    if not zeta >= 0.0:
        raise ValueError(f"zeta = {zeta!r}: must be >= 0")
    wn2 = omega_n_rad_s**2
    a = np.array([[0.0, 1.0, 0.0, 0.0],
                  [stiffness_n_per_m / mass_kg, 0.0, 1.0 / mass_kg, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, 0.0, -wn2, -2.0 * zeta * omega_n_rad_s]])
    b = np.array([[0.0], [0.0], [0.0], [wn2]])
    e = np.array([[0.0], [1.0 / mass_kg], [0.0], [0.0]])
    return a, b, e
