"""``python -m brachiation <command> ...``: the extension's command line, from the bpy module.

In Blender the command runs as ``blender --background [file.blend] --command brachiation ...``
(registered with ``bpy.utils.register_cli_command`` in brachiation_addon/cli.py).  The bpy
module never parses argv, so this entry point does what Blender would: it isolates the user
resources in a temporary directory (before bpy is imported), registers a development extension
repository whose folder holds this source tree as ``brachiation``, enables the extension as
``bl_ext.dev.brachiation`` exactly as Blender does, and calls the SAME handler that the
extension registered, with the same arguments.  ``make setup`` (tools/dev_link.py) provides the
``brachiation`` link in the venv.
"""
import signal

_PENDING_SIGNALS = []


def _hold_signal(signum, _frame) -> None:
    """Until the command's handler runs, SIGINT / SIGTERM are only recorded (an exception
    inside ``import bpy`` can leave Blender half set up and crash on exit); the command handler
    (cli.handle) installs its own afterwards."""
    _PENDING_SIGNALS.append(signum)


if __name__ == "__main__":  # first of all, before the imports
    for _signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_signum, _hold_signal)

import atexit  # noqa: E402
import importlib  # noqa: E402
import os  # noqa: E402

if __name__ == "__main__":
    # One BLAS thread, before numpy loads (as Dask does for its workers): the physics' matrices
    # are tiny, and numpy's OpenBLAS workers only spin beside the bake (measured on the idle
    # 2-core machine, one run each: the demo row's mid-level bake 7.15 -> 6.51 s of user CPU at
    # the same wall time; bench_midlevel's 20-holder traverse 2.28 s of process CPU in 1.36 s
    # wall -> 1.20 s in 1.20 s; the demo's REPORT.json and a high-level bake's identical).  A
    # value already set is kept.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from typing import NoReturn  # noqa: E402

REPO_MODULE = "dev"
EXTENSION_ID = "brachiation"


def _fail(message: str) -> NoReturn:
    print(f"{EXTENSION_ID}: error: {' '.join(message.split())}", file=sys.stderr)
    sys.exit(1)


def _temp_dir(prefix: str) -> str:
    """A temporary directory removed when the process exits."""
    path = tempfile.mkdtemp(prefix=prefix)
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


def _extension_parent(source_dir: str) -> str:
    """A folder that holds the source tree under the extension id (a link if need be)."""
    if os.path.basename(source_dir) == EXTENSION_ID:
        return os.path.dirname(source_dir)
    parent = _temp_dir("brachiation_repo_")
    os.symlink(source_dir, os.path.join(parent, EXTENSION_ID), target_is_directory=True)
    return parent


def main(argv) -> int:
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _hold_signal)
    if "bpy" in sys.modules and "BLENDER_USER_RESOURCES" not in os.environ:
        # Too late to isolate this process: start a clean one.
        env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="brachiation_user_"))
        os.execve(sys.executable, [sys.executable, "-m", EXTENSION_ID, *argv], env)
    if "BLENDER_USER_RESOURCES" not in os.environ:
        os.environ["BLENDER_USER_RESOURCES"] = _temp_dir("brachiation_user_")

    import bpy
    import addon_utils  # lazy on purpose: importable only once bpy is (after the isolation above)

    source_dir = os.path.dirname(os.path.abspath(__file__))
    bpy.context.preferences.extensions.repos.new(
        name=REPO_MODULE, module=REPO_MODULE, custom_directory=_extension_parent(source_dir),
        source='USER')
    module = f"bl_ext.{REPO_MODULE}.{EXTENSION_ID}"
    errors = []
    if addon_utils.enable(module, default_set=True, handle_error=errors.append) is None:
        reason = f"{type(errors[0]).__name__}: {errors[0]}" if errors else "unknown reason"
        _fail(f"could not enable the extension {module}: {reason}")
    cli = importlib.import_module(f"{module}.brachiation_addon.cli")
    if _PENDING_SIGNALS:  # interrupted while starting: nothing was done
        print(f"{EXTENSION_ID}: error: interrupted", file=sys.stderr)
        return 128 + int(_PENDING_SIGNALS[0])
    return cli.handle(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
