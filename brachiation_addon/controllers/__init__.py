"""The controllers: one module each, registered here (one line per controller).

See :mod:`.base` for the interface.  To add a controller: write ``controllers/<name>.py``
building a :class:`.base.Controller` and add its ``register`` line below; the sidebar's enum,
the settings PropertyGroup, the spec's and the command line's ``--controller`` names, the bake,
the Results panel and the report all read the registry.
"""
from . import free, handback, high, low, mid
from .base import (COMBINATIONS, Controller, bind, choices, controllers, enum_items, get, names,
                   register, settings_sections, stages, unbind, unregister)

register(free.CONTROLLER)
register(low.CONTROLLER)
register(mid.CONTROLLER)
register(high.CONTROLLER)
register(handback.CONTROLLER)

__all__ = ["COMBINATIONS", "Controller", "bind", "choices", "controllers", "enum_items", "get",
           "names", "register", "settings_sections", "stages", "unbind", "unregister"]
