"""Enable the extension the way Blender does (``bl_ext.<repo>.brachiation``) for the bpy tests.

Before bpy is imported, BLENDER_USER_RESOURCES points at a temporary directory so that the
tests never touch real preferences.  A temporary extensions repository "dev" holds a symlink
``brachiation`` -> the repository root; the extension is enabled from there, so ``__package__``
is ``bl_ext.dev.brachiation`` as in a real install.  Every test starts from an empty scene.
"""
import os
import pathlib
import sys
import tempfile

_USER_DIR = tempfile.mkdtemp(prefix="brachiation_user_")
os.environ["BLENDER_USER_RESOURCES"] = _USER_DIR

import bpy  # noqa: E402  (must come after BLENDER_USER_RESOURCES)
import addon_utils  # noqa: E402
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
