"""Operators: thin wrappers over ``brachiation_addon`` (build, torque tools, simulate and bake,
live, characters)."""
from . import bake, build, character, live, torque

_MODULES = (build, torque, bake, live, character)


def register() -> None:
    for module in _MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
