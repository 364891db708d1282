"""The Blender side of the extension: scene data, reading the problem, baking, compat.

Layering: ``panels`` -> ``operators`` -> ``brachiation_addon`` -> ``physics`` (docs/CONTRACT.md).
Each module is one concept: ``rig`` (the armature), ``holders``, ``properties`` (settings),
``problem`` (scene -> physics inputs), ``torque`` (torque F-curves), ``bake`` (simulate and
key), ``fcurve_io`` (bulk keys), ``compat`` (Blender-version differences), ``errors``.
"""
import importlib
import importlib.util


def _cli():
    """The headless command module (``cli.py``, part B of issue 3) if it exists yet."""
    if importlib.util.find_spec(f"{__name__}.cli") is None:
        return None
    return importlib.import_module(f"{__name__}.cli")


def register() -> None:
    from . import character, properties
    properties.register()
    character.register()
    cli = _cli()
    if cli is not None:
        cli.register()


def unregister() -> None:
    from . import properties
    cli = _cli()
    if cli is not None:
        cli.unregister()
    character.unregister()
    properties.unregister()
