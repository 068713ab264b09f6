"""The CRR two-link arm (§6.2, App. D): parameters, kinematic maps, MJCF model, dynamics.

Modules: :mod:`~pneuarm.arm.params` (``ArmParams``), :mod:`~pneuarm.arm.geometry` (slider-crank
maps, moment arms, torque <-> force), :mod:`~pneuarm.arm.model` (MJCF generation, consistent
configurations), :mod:`~pneuarm.arm.dynamics` (Pinocchio full and simplified models, eq. 105
linearisation), :mod:`~pneuarm.arm.report` (measured numbers for ``docs/arm.md``).
"""
