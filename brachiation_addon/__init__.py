"""The Blender side of the extension: scene data, reading the problem, baking, compat.

Layering: ``panels`` -> ``operators`` -> ``brachiation_addon`` -> ``physics`` (docs/CONTRACT.md).
Each module is one concept: ``rig`` (the armature), ``orientation`` (which way it faces),
``holders``, ``properties`` (settings), ``controllers`` (one module per controller, and the
registry), ``problem`` (scene -> physics inputs), ``torque`` (torque F-curves), ``bake``
(simulate and key), ``live`` (the timeline steps the physics), ``fcurve_io`` (bulk keys),
``compat`` (Blender-version differences), ``errors``, ``cli`` (the command line), ``character`` / ``gibbon`` (a character driven by
the rig).
"""


def _parts():
    # Lazy on purpose: bpy-free modules of this package (the batch runner) import without bpy.
    from . import character, cli, live, properties
    return properties, character, live, cli


def register() -> None:
    for part in _parts():
        part.register()


def unregister() -> None:
    for part in reversed(_parts()):
        part.unregister()
