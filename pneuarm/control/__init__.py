"""Controllers: the interface, the inner force loops and every registered position controller."""

from pneuarm.control import open_loop, pid  # noqa: F401  (modules register their controllers)
from pneuarm.control import iol  # noqa: F401  (registers force loop "iol")
from pneuarm.control import lqt  # noqa: F401  (registers "lqt")
from pneuarm.control.base import Controller, Measurement, PlantInfo, make_controller, registry

__all__ = ["Controller", "Measurement", "PlantInfo", "make_controller", "registry"]
