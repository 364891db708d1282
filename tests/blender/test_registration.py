"""Enable, disable, enable, disable leaves no classes, properties, handlers, menus or commands."""
import importlib.util

import bpy


def _state():
    handlers = {name: len(getattr(bpy.app.handlers, name)) for name in dir(bpy.app.handlers)
                if not name.startswith("_") and isinstance(getattr(bpy.app.handlers, name), list)}
    return {
        "classes": sorted(n for n in dir(bpy.types) if n.upper().startswith("BRACHIATION")),
        "object_props": sorted(n for n in ("brachiation", "brachiation_holder")
                               if hasattr(bpy.types.Object, n)),
        "pose_bone_props": hasattr(bpy.types.PoseBone, "brachiation"),
        "add_menu": len(bpy.types.VIEW3D_MT_add._dyn_ui_initialize()),
        "handlers": handlers,
    }


def _cli_command_registered(capfd) -> bool:
    """True when a "brachiation" command exists: registering a probe then warns "duplicate"."""
    capfd.readouterr()
    handle = bpy.utils.register_cli_command("brachiation", lambda argv: 0)
    bpy.utils.unregister_cli_command(handle)
    return "duplicate" in capfd.readouterr().err


def test_enable_disable_twice_leaves_nothing(toggle, capfd):
    enable, disable, module = toggle
    has_cli = importlib.util.find_spec(f"{module}.brachiation_addon.cli") is not None
    disable()
    baseline = _state()
    assert baseline["classes"] == [] and baseline["object_props"] == []
    assert not baseline["pose_bone_props"]
    assert not _cli_command_registered(capfd)
    for _ in range(2):
        enable()
        on = _state()
        assert "BRACHIATION_OT_simulate_bake" in on["classes"]
        assert "BRACHIATION_PT_main" in on["classes"]
        assert on["object_props"] == ["brachiation", "brachiation_holder"]
        assert on["pose_bone_props"]
        assert on["add_menu"] == baseline["add_menu"] + 1
        assert _cli_command_registered(capfd) == has_cli
        disable()
        assert _state() == baseline
        assert not _cli_command_registered(capfd)
