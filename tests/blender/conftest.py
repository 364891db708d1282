"""Enable the extension the way Blender does (``bl_ext.<repo>.brachiation``) for the bpy tests.

Before bpy is imported, BLENDER_USER_RESOURCES points at a temporary directory so that the
tests never touch real preferences.  A temporary extensions repository "dev" holds a symlink
``brachiation`` -> the repository root; the extension is enabled from there, so ``__package__``
is ``bl_ext.dev.brachiation`` as in a real install.  Every test starts from an empty scene.
"""
import importlib
import json
import os
import pathlib
import sys
import tempfile

_USER_DIR = tempfile.mkdtemp(prefix="brachiation_user_")
os.environ["BLENDER_USER_RESOURCES"] = _USER_DIR

import bpy  # noqa: E402  (must come after BLENDER_USER_RESOURCES)
import addon_utils  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
REPO_MODULE = "dev"
MODULE = f"bl_ext.{REPO_MODULE}.brachiation"

_EXT_PARENT = tempfile.mkdtemp(prefix="brachiation_repo_")
os.symlink(REPO_ROOT, os.path.join(_EXT_PARENT, "brachiation"), target_is_directory=True)
bpy.context.preferences.extensions.repos.new(
    name=REPO_MODULE, module=REPO_MODULE, custom_directory=_EXT_PARENT, source='USER')


def enable():
    mod = addon_utils.enable(MODULE, default_set=True, handle_error=None)
    assert mod is not None, f"could not enable {MODULE}"
    return mod


def disable():
    addon_utils.disable(MODULE, default_set=True, handle_error=None)


enable()


@pytest.fixture
def ext():
    """The enabled extension package (``bl_ext.dev.brachiation``)."""
    if MODULE not in sys.modules or not hasattr(bpy.types.Object, "brachiation"):
        enable()
    return sys.modules[MODULE]


@pytest.fixture(autouse=True)
def empty_scene():
    """Every test starts from an empty factory scene (the extension stays enabled)."""
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    yield bpy.context.scene


@pytest.fixture
def tmp_blend(tmp_path):
    return str(tmp_path / "scene.blend")


class _Modules:
    """The extension's modules, imported under their real ``bl_ext`` package name."""

    def __getattr__(self, name):
        sub = {"physics": "physics", "operators": "operators"}.get(name, f"brachiation_addon.{name}")
        return importlib.import_module(f"{MODULE}.{sub}")


@pytest.fixture
def write_json(tmp_path):
    """``write_json(name, data)``: ``data`` as JSON in the test's tmp_path; returns the path."""

    def write(name, data):
        path = tmp_path / name
        path.write_text(json.dumps(data))
        return str(path)
    return write


@pytest.fixture
def run_cli(mods, capsys):
    """``run_cli(*argv)`` runs the ``brachiation`` command handler in-process and returns
    ``(exit status, stdout, stderr)``."""
    def run(*argv):
        rc = mods.cli.handle([str(a) for a in argv])
        captured = capsys.readouterr()
        return rc, captured.out, captured.err
    return run


@pytest.fixture
def error_line():
    """``error_line(stderr)``: asserts stderr is one ``brachiation: error: ...`` line, returns it."""
    def one(err):
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1, f"expected one stderr line, got {lines!r}"
        assert lines[0].startswith("brachiation: error: "), lines
        return lines[0]
    return one


@pytest.fixture
def mods(ext):
    """``mods.rig``, ``mods.holders``, ``mods.bake``, ... ``mods.physics``."""
    return _Modules()


#: A free swing (zero torque) from theta_h = -40 deg with the left hand on holder 0 at (0, 0):
#: the right palm comes almost to rest at about t = 1.0 s (frame 25 at 24 fps, start frame 1)
#: near (0.861, -0.794).  ``grasp_scene`` puts holder 1 there, so the right hand grasps it.
GRASP_START_THETA_H_DEG = -40.0


@pytest.fixture
def grasp_scene(mods, empty_scene):
    """Scene with holders 0, 1 (where the free swing's right palm stops), 2 and a rig.

    Returns (scene, rig, holder objects).  Frame range 1..49 at 24 fps (2 s).
    """
    ph = mods.physics
    params = ph.PrimateParams()
    start = ph.StartState(theta_h_deg=GRASP_START_THETA_H_DEG)
    probe = ph.Simulator(params, ph.HolderLayout(((0.0, 0.0), (5.0, 0.0))), ph.SimSettings(),
                         start).run(None, 2.0, sample_dt_s=1 / 24)
    speed = np.linalg.norm(probe.palm_vel_m_s[:, 1], axis=1)
    i = int(np.argmin(np.where((probe.time_s > 0.5) & (probe.time_s < 1.5), speed, np.inf)))
    x1, z1 = probe.palm_pos_m[i, 1]
    scene = empty_scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 49
    hs = [mods.holders.add_holder(scene, 0.0, 0.0, 0.02),
          mods.holders.add_holder(scene, float(x1), float(z1), 0.02),
          mods.holders.add_holder(scene, float(x1) + 0.9, float(z1), 0.02)]
    rig = mods.rig.build_primate(scene, params)
    rig.brachiation.start.theta_h_deg = GRASP_START_THETA_H_DEG
    rig.brachiation.controller = 'free'
    return scene, rig, hs


@pytest.fixture
def toggle():
    """(enable, disable, module name) for registration tests; re-enables afterwards."""
    yield enable, disable, MODULE
    if not hasattr(bpy.types.Object, "brachiation"):
        enable()


ICONS = frozenset(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


class RecordingLayout:
    """Stands in for UILayout (background bpy has no editor areas to draw in): records what a
    ``draw()`` asks for (property names, operator ids, label texts, list properties) and checks
    that each resolves, icons included, in this Blender version."""

    def __init__(self, log=None):
        self.log = [] if log is None else log
        self.use_property_split = False
        self.enabled = True

    def _sub(self, *args, **kwargs):
        return RecordingLayout(self.log)

    column = row = box = split = _sub

    @staticmethod
    def _icon(kwargs):
        icon = kwargs.get("icon")
        assert icon is None or icon in ICONS, f"no icon {icon!r} in this Blender"

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{data} has no property {name!r}"
        self._icon(kwargs)
        self.log.append(name)

    def operator(self, idname, **kwargs):
        module, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), op), idname
        self._icon(kwargs)
        self.log.append(idname)

    def label(self, text="", **kwargs):
        self._icon(kwargs)
        self.log.append(text)

    def separator(self, **kwargs):
        pass

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kwargs):
        assert hasattr(bpy.types, list_type), list_type
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(prop)


@pytest.fixture
def draw_panel():
    """``draw_panel(name)``: the record of panel ``bpy.types.<name>`` drawn in the current
    context, or None when its poll hides it.  ``draw_panel.Layout`` is :class:`RecordingLayout`."""
    def draw(name, context=None):
        context = context or bpy.context
        cls = getattr(bpy.types, name)
        if hasattr(cls, "poll") and not cls.poll(context):
            return None
        panel = type("PanelStandIn", (), {})()  # draw() only uses self.layout
        panel.layout = RecordingLayout()
        cls.draw(panel, context)
        return panel.layout.log
    draw.Layout = RecordingLayout
    return draw


# Tests of what does not depend on the Blender version (the JSON parsers' fuzzing, the paper's
# experiment tables) run with the newest bpy only; `make test` runs the rest on 4.2 and 4.5 too.
NEWEST = (5, 0, 0)


def pytest_configure(config):
    config.addinivalue_line("markers", "newest_bpy_only: version-independent; runs with bpy "
                            f"{NEWEST[0]}.{NEWEST[1]} and later only")


def pytest_collection_modifyitems(config, items):
    if bpy.app.version >= NEWEST:
        return
    skip = pytest.mark.skip(reason=f"version-independent: run with bpy {NEWEST[0]}.{NEWEST[1]}")
    for item in items:
        if item.get_closest_marker("newest_bpy_only"):
            item.add_marker(skip)


# bpy 4.2 (and 4.5) from PyPI can crash or hang in the interpreter's teardown once the Rigify
# add-on was imported (the character tests' meta-rig; it happens without this extension too).
# After the session has reported, leave at once with pytest's own exit status.
_EXIT_STATUS = {}


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS["status"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    if bpy.app.version < (5, 0, 0) and "status" in _EXIT_STATUS:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS["status"])

