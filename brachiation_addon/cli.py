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
from typing import Sequence

import bpy

from .bake_command import add_parser as add_bake_parser
from .bake_command import bake, controller_names  # noqa: F401 (the command's API)
from .batch import add_parser as add_batch_parser
from .batch import run_command as run_batch_command
from .command import COMMAND, CommandParser, run_handler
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
def handle(argv: Sequence[str], log=print) -> int:
    """The command handler: ``argv`` is the list of arguments after ``--command brachiation``.

    Returns the exit status; prints one line on stderr on failure (command.run_handler).
    ``log`` prints the success summary (scripts may pass a no-op).
    """
    def dispatch(args):
        if args.action == "bake":
            bake(args, log=log)
        elif args.action == "experiment":
            run_experiment(args, log=log)
        else:
            return run_batch_command(args, log=log)
        return None
    return run_handler(argv, build_parser(), dispatch)


def register() -> None:
    global _cli_handle
    if _cli_handle is None:
        _cli_handle = bpy.utils.register_cli_command(COMMAND, handle)


def unregister() -> None:
    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
