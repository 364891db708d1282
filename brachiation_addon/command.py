"""What the command line's actions share (``cli.py`` dispatches, ``bake_command.py`` and
``experiment.py`` run them): the command's name and exit statuses, the one-line usage error, an
argparse parser that raises it, and path normalisation.  No bpy, and it imports none of the
actions, so that each action can import it without a cycle.
"""
from __future__ import annotations

import argparse
import os
import signal
from typing import List, Optional

from .errors import BrachiationError

COMMAND = "brachiation"
EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
#: The shell's convention for a process ended by a signal: 128 + the signal number.
EXIT_SIGINT = 128 + int(signal.SIGINT)    # 130
EXIT_SIGTERM = 128 + int(signal.SIGTERM)  # 143


class UsageError(BrachiationError):
    """Bad command-line arguments."""


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived (a BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` swallows it); ``exit_status`` is the conventional 130 or 143."""

    def __init__(self, signum: int):
        super().__init__("interrupted")
        self.signum = int(signum)
        self.exit_status = 128 + int(signum)


#: Signals received while a command runs (cli.handle's handler records them before raising
#: :class:`Interrupted`): when the raise happens inside a callback that Blender calls from C (a
#: handler or property update during a save or render), Blender prints and drops it, so the
#: command checks this record at its next step (:func:`check_interrupted`).
RECEIVED_SIGNALS: List[int] = []


def check_interrupted() -> None:
    """Raise :class:`Interrupted` when SIGINT or SIGTERM arrived (see RECEIVED_SIGNALS)."""
    if RECEIVED_SIGNALS:
        raise Interrupted(RECEIVED_SIGNALS[0])


class CommandParser(argparse.ArgumentParser):
    """argparse that raises (one line) instead of printing usage and calling sys.exit."""

    def error(self, message: str) -> None:  # noqa: D401 (argparse API)
        raise UsageError(f"{message} (see: {self.prog} --help)")


def abs_path(path: Optional[str]) -> Optional[str]:
    """``path`` made absolute (``~`` expanded); None stays None."""
    return None if path is None else os.path.abspath(os.path.expanduser(path))


def one_line(text: object) -> str:
    """``text`` on one line (whitespace runs, newlines included, become one space)."""
    return " ".join(str(text).split()) or "unknown error"
