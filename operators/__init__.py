"""Operators: thin wrappers over ``brachiation_addon`` (build, torque tools, simulate and bake)."""


def register() -> None:
    from . import build, torque, bake
    build.register()
    torque.register()
    bake.register()
    from . import character
    character.register()


def unregister() -> None:
    from . import build, torque, bake
    from . import character
    character.unregister()
    bake.unregister()
    torque.unregister()
    build.unregister()
