"""Panels: View3D > Sidebar > Brachiation (the main panel and its sub-panels, then Character)."""
from . import character, sidebar

_MODULES = (sidebar, character)


def register() -> None:
    for module in _MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
