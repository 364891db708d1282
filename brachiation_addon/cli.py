"""The headless command: ``blender --background [file.blend] --command brachiation bake ...``.

:func:`register` registers :func:`handle` with ``bpy.utils.register_cli_command``; the bpy
module (which never parses argv) reaches the same handler through the repository's root
``__main__.py`` (``python -m brachiation bake ...``).  Usage::

    brachiation bake [--spec SPEC.json] [--blend FILE.blend | FILE.blend]
                     [--controller free|low|mid|mid-low|high|high-low] [--refine REFINE.json]
                     --out OUT.blend --report REPORT.json [--render PREVIEW.png]
    brachiation experiment --spec SPEC.json --out FOLDER [--rows FS,L,...]   (experiment.py)

With ``--spec`` the scene is built from SPEC.json (spec.py) in an empty file (or in the given
.blend, which must then have no rig); with a .blend alone, that file's rig, holders and torque
F-curves are baked as they are.  The .blend is ``--blend``, the positional argument, or the file
Blender already loaded (``blender --background FILE.blend --command brachiation ...``).  Then the scene is
simulated and baked with the same ``bake.simulate_and_bake`` the sidebar operator uses, the
report (report.py) and, with ``--render``, a stroboscopic preview (preview.py) are written.

The actions live in their own modules: ``bake`` in bake_command.py, ``experiment`` in
experiment.py; what they share (exit statuses, the usage error, paths) in command.py.

Exit status 0 on success.  On any failure: a single line ``brachiation: error: <reason>`` on
stderr, a non-zero status (2 for bad arguments or input, 1 for an internal error), and no
output is replaced unless all are (outputs.py).  SIGINT / SIGTERM: the one line
``brachiation: error: interrupted``, the temporary files removed, the old outputs intact, exit
status 130 / 143.
"""
from __future__ import annotations

import argparse
import signal
import sys
from typing import Sequence

import bpy

from .bake_command import add_parser as add_bake_parser
from .bake_command import bake, controller_names  # noqa: F401 (the command's API)
from .batch import add_parser as add_batch_parser
from .batch import run_command as run_batch_command
from .command import (COMMAND, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_OK, RECEIVED_SIGNALS,
                      CommandParser, Interrupted, UsageError, one_line)
from .errors import BrachiationError
from .experiment import add_parser as add_experiment_parser
from .experiment import run_experiment

_cli_handle = None


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog=COMMAND, description="Brachiation for Blender, headless.")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=CommandParser)
    sub.required = True
    add_bake_parser(sub)  # ``bake`` (bake_command.py)
    add_experiment_parser(sub)  # ``experiment``: the paper's Table 2 / Figure 4 (experiment.py)
    add_batch_parser(sub)  # ``batch``: many bakes on a Dask cluster (batch.py)
    return parser


# -- the handler ---------------------------------------------------------------------------------
def _raise_interrupted(signum, _frame) -> None:
    RECEIVED_SIGNALS.append(int(signum))
    raise Interrupted(signum)


def _catch_signals():
    """SIGINT and SIGTERM raise :class:`Interrupted` (so that every ``finally`` runs: temporary
    files removed); returns the previous handlers, for :func:`_restore_signals`."""
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[signum] = signal.signal(signum, _raise_interrupted)
        except ValueError:  # not the main thread: leave the signals alone
            break
    return previous


def _restore_signals(previous) -> None:
    for signum, handler in previous.items():
        signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


def _error(text: str) -> None:
    print(f"{COMMAND}: error: {text}", file=sys.stderr, flush=True)


def handle(argv: Sequence[str], log=print) -> int:
    """The command handler: ``argv`` is the list of arguments after ``--command brachiation``.

    Returns the exit status; prints one line on stderr on failure.  ``log`` prints the success
    summary (scripts may pass a no-op).
    """
    RECEIVED_SIGNALS.clear()
    previous = _catch_signals()
    try:
        try:
            return _run(list(argv), log)
        except (Interrupted, KeyboardInterrupt) as err:
            _error("interrupted")
            return getattr(err, "exit_status", 128 + int(signal.SIGINT))
    finally:
        _restore_signals(previous)


def _run(argv, log) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        _error(one_line(err))
        return EXIT_BAD_INPUT
    except SystemExit as exit_:  # --help
        return int(exit_.code or 0)
    try:
        if args.action == "bake":
            bake(args, log=log)
        elif args.action == "experiment":
            run_experiment(args, log=log)
        elif args.action == "batch":
            return run_batch_command(args, log=log)
        return EXIT_OK
    except BrachiationError as err:
        _error(one_line(err))
        return EXIT_BAD_INPUT
    except Exception as err:  # a bug: still one line, and no output written
        _error(f"internal error: {type(err).__name__}: {one_line(err)}")
        return EXIT_INTERNAL


def register() -> None:
    global _cli_handle
    if _cli_handle is None:
        _cli_handle = bpy.utils.register_cli_command(COMMAND, handle)


def unregister() -> None:
    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
