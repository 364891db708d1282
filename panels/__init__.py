"""Panels: View3D > Sidebar > Brachiation."""


def register() -> None:
    from . import sidebar
    sidebar.register()
    from . import character
    character.register()


def unregister() -> None:
    from . import sidebar
    from . import character
    character.unregister()
    sidebar.unregister()
