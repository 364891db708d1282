"""Panels: View3D > Sidebar > Brachiation."""
from . import sidebar


def register() -> None:
    sidebar.register()


def unregister() -> None:
    sidebar.unregister()
