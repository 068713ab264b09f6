"""The CRR two-link arm (§6.2, App. D): parameters, kinematic maps, MJCF model, dynamics.

Modules: :mod:`~pneuarm.plants.arm.params` (``ArmParams``), :mod:`~pneuarm.plants.arm.geometry` (slider-crank
maps, moment arms, torque <-> force), :mod:`~pneuarm.plants.arm.model` (MJCF generation, consistent
configurations), :mod:`~pneuarm.plants.arm.dynamics` (Pinocchio full and simplified models, eq. 105
linearisation), :mod:`~pneuarm.plants.arm.report` (measured numbers for ``docs/arm.md``).
"""
