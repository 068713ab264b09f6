"""Valve, orifice, chamber and cylinder models of the pneumatic actuator (thesis §3.1-3.4)."""

from pneuarm.pneumatics.cylinder import (
    ActuatorConst,
    actuator_const,
    equilibrium_state,
    friction_force,
    pneumatic_force,
    pneumatic_stiffness,
)
from pneuarm.pneumatics.orifice import flow_constants, flow_function, orifice_mass_flow
from pneuarm.pneumatics.valve import equivalent_area, port_pressures, voltage_for_area

__all__ = [
    "ActuatorConst",
    "actuator_const",
    "equilibrium_state",
    "equivalent_area",
    "flow_constants",
    "flow_function",
    "friction_force",
    "orifice_mass_flow",
    "pneumatic_force",
    "pneumatic_stiffness",
    "port_pressures",
    "voltage_for_area",
]
