"""Panels draw without errors (through a recording layout; background has no editor areas)."""
import bpy


class _Layout:
    """Stands in for UILayout: records prop/operator calls and checks that they resolve."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = False
        self.enabled = True

    def _sub(self, *args, **kwargs):
        return _Layout(self.log)

    column = row = box = split = _sub

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{data} has no property {name!r}"
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        module, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), op), idname
        self.log.append(("operator", idname))

    def label(self, **kwargs):
        self.log.append(("label", kwargs.get("text", "")))

    def separator(self, **kwargs):
        pass


def _draw_all(context):
    log = []
    for name in ("BRACHIATION_PT_main", "BRACHIATION_PT_parameters", "BRACHIATION_PT_torque",
                 "BRACHIATION_PT_bake", "BRACHIATION_PT_results"):
        cls = getattr(bpy.types, name)
        if hasattr(cls, "poll") and not cls.poll(context):
            log.append(("hidden", name))
            continue
        panel = type("PanelStandIn", (), {})()  # draw() only uses self.layout
        panel.layout = _Layout(log)
        cls.draw(panel, context)
    return log


def test_panels_draw_empty_and_baked(mods, grasp_scene):
    log = _draw_all(bpy.context)
    assert ("operator", "brachiation.add_primate") in log
    scene, rig, hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    log = _draw_all(bpy.context)
    assert ("label", "Not baked yet") in log
    assert ("operator", "brachiation.simulate_bake") in log
    assert ("operator", "brachiation.resimulate_from_frame") in log
    mods.bake.simulate_and_bake(scene, rig, "free")
    log = _draw_all(bpy.context)
    assert any(kind == "label" and text.startswith("Smallest D_gt") for kind, text in log)
    assert ("prop", "kinetic_energy_j") in log and ("prop", "torque_nm") in log


def test_add_menu_entries(mods):
    log = []

    class Menu:
        layout = _Layout(log)

    mods.operators.build.menu_add(Menu(), bpy.context)
    assert ("operator", "brachiation.add_primate") in log
    assert ("operator", "brachiation.add_holders") in log
