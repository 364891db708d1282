"""Brachiation for Blender: animate primate brachiation with physics (Zhang & Wong,
"Animating Brachiation").  Blender extension entry point; the manifest is blender_manifest.toml.

Nothing happens at import time: :func:`register` registers the extension's data
(``brachiation_addon``: properties and the command-line command), then its operators, then its
panels; :func:`unregister` undoes that in reverse order.
"""


def _parts():
    # Lazy on purpose: importing the package (a Dask worker, the bpy-free physics) loads no bpy.
    from . import brachiation_addon, operators, panels
    return brachiation_addon, operators, panels


def register() -> None:
    for part in _parts():
        part.register()


def unregister() -> None:
    for part in reversed(_parts()):
        part.unregister()
