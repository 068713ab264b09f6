"""Controllers: the interface, the inner force loops and every registered position controller."""

import pneuarm.control.impedance  # noqa: F401  (registers "impedance")
import pneuarm.control.iol  # noqa: F401  (registers force loop "iol")
import pneuarm.control.lqt  # noqa: F401  (registers "lqt")
import pneuarm.control.mpc  # noqa: F401  (registers "mpc-v1", "mpc-v2")
import pneuarm.control.smc  # noqa: F401  (registers "smc")
from pneuarm.control import open_loop, pid  # noqa: F401  (modules register their controllers)
from pneuarm.control.base import Controller, Measurement, PlantInfo, make_controller, registry

__all__ = ["Controller", "Measurement", "PlantInfo", "make_controller", "registry"]
