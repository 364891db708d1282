"""Operators: thin wrappers over ``brachiation_addon`` (build, torque tools, simulate and bake, live)."""
from . import bake, build, live, torque

_MODULES = (build, torque, bake, live)


def register() -> None:
    for module in _MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
