"""Operators: thin wrappers over ``brachiation_addon`` (build, torque tools, simulate and bake)."""
from . import bake, build, torque

_MODULES = (build, torque, bake)


def register() -> None:
    for module in _MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
