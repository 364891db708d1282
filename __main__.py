"""``python -m brachiation <command> ...``: the extension's command line, from the bpy module.

In Blender the command runs as ``blender --background [file.blend] --command brachiation ...``
(registered with ``bpy.utils.register_cli_command`` in brachiation_addon/cli.py).  The bpy
module never parses argv, so this entry point does what Blender would: it isolates the user
resources in a temporary directory (before bpy is imported), registers a development extension
repository whose folder holds this source tree as ``brachiation``, enables the extension as
``bl_ext.dev.brachiation`` exactly as Blender does, and calls the SAME handler that the
extension registered, with the same arguments.  ``make setup`` (tools/dev_link.py) provides the
``brachiation`` link in the venv.

``python -m brachiation batch ...`` is the exception: the batch only plans jobs and starts
processes (each bake is its own ``python -m brachiation bake``), so it runs without bpy, with the
extension's own ``batch`` parser and handler (brachiation_addon/batch.py, the same that
brachiation_addon/cli.py registers for ``blender --command brachiation batch``), the same
arguments, exit statuses and error lines.  Without bpy the client starts Dask's local workers by
fork (batch.local_start_method) and saves the 1-2 s of starting Blender and enabling the
extension.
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
import hashlib  # noqa: E402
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
import time  # noqa: E402
from importlib import metadata  # noqa: E402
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


def _wheel_cache_key(source_dir: str) -> str:
    """What the extracted wheels depend on: the bundled wheels' names and sizes, Python's and
    bpy's versions (a changed wheel or another Blender gets its own cache entry)."""
    h = hashlib.sha256()
    wheels = os.path.join(source_dir, "wheels")
    for name in sorted(os.listdir(wheels)):
        if name.endswith(".whl"):
            h.update(f"{name}:{os.path.getsize(os.path.join(wheels, name))};".encode())
    try:
        bpy_version = metadata.version("bpy")
    except metadata.PackageNotFoundError:
        bpy_version = "?"
    h.update(f"python{sys.version_info[0]}.{sys.version_info[1]};bpy{bpy_version}".encode())
    return h.hexdigest()[:16]


def _link_wheel_cache(user_dir: str, source_dir: str = "") -> None:
    """Keep the extension's extracted wheels between runs.

    Each run isolates Blender's user resources in a fresh folder, so Blender's wheel manager
    would extract the bundled wheels (mujoco, scipy: about 1,800 files) into
    ``<user>/extensions/.local`` on every run, about 1.5-2 s of each ``python -m brachiation``
    (measured on the demo's 10 s mid-level bake: 6.2 s with the extraction, 4.7 s without).  An
    installed Blender extracts them once.  Here ``.local`` is a link into a cache,
    ``$BRACHIATION_WHEEL_CACHE`` (default ``$XDG_CACHE_HOME/brachiation/wheels``, ``off``: no
    cache), one entry per :func:`_wheel_cache_key`: a complete entry is used as it is (the wheel
    manager finds every wheel in place and writes nothing); else this run extracts into a
    private folder of the cache, which becomes the entry at exit by one atomic rename, after
    the extension was enabled (so an entry is never partial, and two first runs at once do not
    mix their files).  Nothing happens without bundled wheels (a clone before ``make build``).
    """
    source_dir = source_dir or os.path.dirname(os.path.abspath(__file__))
    root = os.environ.get("BRACHIATION_WHEEL_CACHE", "")
    if root == "off" or not os.path.isdir(os.path.join(source_dir, "wheels")):
        return
    if not root:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"),
                            "brachiation", "wheels")
    try:
        key = _wheel_cache_key(source_dir)
        entry = os.path.join(root, key)
        local = os.path.join(user_dir, "extensions", ".local")
        os.makedirs(os.path.dirname(local), exist_ok=True)
        if os.path.isfile(os.path.join(entry, _CACHE_COMPLETE)):
            os.symlink(entry, local, target_is_directory=True)
            return
        os.makedirs(root, exist_ok=True)
        _remove_stale_extractions(root)
        private = tempfile.mkdtemp(prefix=f".{key}-{os.getpid()}-", dir=root)
        os.symlink(private, local, target_is_directory=True)
    except OSError:  # no cache (read-only home, ...): Blender extracts into the fresh folder
        return
    _WHEEL_CACHE_PENDING.append((private, entry))
    atexit.register(_publish_wheel_cache)


def _remove_stale_extractions(root: str) -> None:
    """Private extractions left by runs that were killed: their process is gone and they are
    more than a day old."""
    for name in os.listdir(root):
        parts = name.split("-")
        if not name.startswith(".") or len(parts) < 3 or not parts[1].isdigit():
            continue
        path = os.path.join(root, name)
        try:
            if time.time() - os.path.getmtime(path) < 86400.0:
                continue
            os.kill(int(parts[1]), 0)
        except ProcessLookupError:
            shutil.rmtree(path, ignore_errors=True)
        except OSError:
            continue


_CACHE_COMPLETE = "brachiation-cache-complete"
_WHEEL_CACHE_PENDING = []
_ENABLED = []


def _publish_wheel_cache() -> None:
    """At exit: the private extraction becomes the cache entry (when the extension was enabled
    and no other run got there first); otherwise it is removed."""
    for private, entry in _WHEEL_CACHE_PENDING:
        try:
            if _ENABLED and not os.path.exists(entry):
                with open(os.path.join(private, _CACHE_COMPLETE), "w", encoding="utf-8"):
                    pass
                os.rename(private, entry)
                continue
        except OSError:
            pass
        shutil.rmtree(private, ignore_errors=True)


def _batch_main(argv) -> int:
    """``python -m brachiation batch ...`` without bpy: the ``batch`` action's parser and
    handler (batch.add_parser, batch.run_command) in the same frame as the extension's CLI
    (command.run_handler: one failure line, exit statuses 2 / 1 / 130, SIGINT / SIGTERM raise
    Interrupted and the batch stops cleanly).  The parser is built as cli.build_parser builds
    it (program ``brachiation``, the action as a subcommand), so that its messages are the
    same."""
    package = __package__ or EXTENSION_ID
    command = importlib.import_module(f"{package}.brachiation_addon.command")
    batch = importlib.import_module(f"{package}.brachiation_addon.batch")
    parser = command.CommandParser(prog=command.COMMAND, description="Brachiation for Blender, headless.")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=command.CommandParser)
    sub.required = True
    batch.add_parser(sub)
    # (signals that came while starting were only recorded: nothing is run then)
    return command.run_handler(argv, parser, lambda args: batch.run_command(args, log=print),
                               pending_signals=list(_PENDING_SIGNALS))


def main(argv) -> int:
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _hold_signal)
    if list(argv[:1]) == ["batch"]:
        return _batch_main(list(argv))
    if "bpy" in sys.modules and "BLENDER_USER_RESOURCES" not in os.environ:
        # Too late to isolate this process: start a clean one.
        env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="brachiation_user_"))
        os.execve(sys.executable, [sys.executable, "-m", EXTENSION_ID, *argv], env)
    if "BLENDER_USER_RESOURCES" not in os.environ:
        os.environ["BLENDER_USER_RESOURCES"] = _temp_dir("brachiation_user_")
        _link_wheel_cache(os.environ["BLENDER_USER_RESOURCES"])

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
    _ENABLED.append(module)
    cli = importlib.import_module(f"{module}.brachiation_addon.cli")
    if _PENDING_SIGNALS:  # interrupted while starting: nothing was done
        print(f"{EXTENSION_ID}: error: interrupted", file=sys.stderr)
        return 128 + int(_PENDING_SIGNALS[0])
    return cli.handle(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
