"""Controllers: the interface, the inner force loops and every registered position controller."""

from pneuarm.control import pid  # noqa: F401  (registers "pid")
from pneuarm.control.base import Controller, Measurement, PlantInfo, make_controller, registry

__all__ = ["Controller", "Measurement", "PlantInfo", "make_controller", "registry"]
