"""Panels: View3D > Sidebar > Brachiation."""


def register() -> None:
    from . import sidebar
    sidebar.register()


def unregister() -> None:
    from . import sidebar
    sidebar.unregister()
