"""Brachiation for Blender: animate primate brachiation with physics (Zhang & Wong,
"Animating Brachiation").  Blender extension entry point; the manifest is blender_manifest.toml.

Nothing happens at import time: :func:`register` registers the extension's data
(``brachiation_addon``: properties and the command-line command), then its operators, then its
panels; :func:`unregister` undoes that in reverse order.
"""


def register() -> None:
    from . import brachiation_addon, operators, panels
    brachiation_addon.register()
    operators.register()
    panels.register()


def unregister() -> None:
    from . import brachiation_addon, operators, panels
    panels.unregister()
    operators.unregister()
    brachiation_addon.unregister()
