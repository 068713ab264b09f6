"""Controllers: the interface, the inner force loops and every registered position controller.

Every module of this package is imported here, and those that define a controller or a force
loop register it (``@register``), so a new controller is one new file in this folder.
"""

import importlib
import pkgutil

from pneuarm.control.base import Controller, Measurement, PlantInfo, make_controller, registry

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["Controller", "Measurement", "PlantInfo", "make_controller", "registry"]
