"""What the command line's actions share (``cli.py`` dispatches, ``bake_command.py`` and
``experiment.py`` run them): the command's name and exit statuses, the one-line usage error, an
argparse parser that raises it, and path normalisation.  No bpy, and it imports none of the
actions, so that each action can import it without a cycle.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
from typing import Callable, List, Optional, Sequence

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


#: Signals received while a command runs (run_handler's signal handler records them before raising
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


# -- the handler's frame (bpy-free: the extension's CLI and ``python -m brachiation batch``) ------
def error_line(text: str) -> None:
    """The one failure line on stderr: ``brachiation: error: <text>``."""
    print(f"{COMMAND}: error: {text}", file=sys.stderr, flush=True)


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


def run_handler(argv: Sequence[str], parser: argparse.ArgumentParser,
                dispatch: Callable[[argparse.Namespace], Optional[int]],
                pending_signals: Sequence[int] = ()) -> int:
    """A command handler's frame: parse ``argv`` with ``parser``, call ``dispatch(args)`` (its
    return value the exit status, None for success), and turn every failure into the one line
    and its status: a usage error or BrachiationError 2, any other exception ``internal error:
    ...`` 1, SIGINT / SIGTERM (they raise :class:`Interrupted` meanwhile) ``interrupted`` and
    130 / 143; ``--help`` its own status.  ``pending_signals``: signals that arrived before
    (nothing is run).  The signal handlers are restored on return."""
    RECEIVED_SIGNALS.clear()
    previous = _catch_signals()
    try:
        try:
            if pending_signals:
                raise Interrupted(pending_signals[0])
            try:
                args = parser.parse_args(list(argv))
            except UsageError as err:
                error_line(one_line(err))
                return EXIT_BAD_INPUT
            except SystemExit as exit_:  # --help
                return int(exit_.code or 0)
            try:
                status = dispatch(args)
                return EXIT_OK if status is None else int(status)
            except BrachiationError as err:
                error_line(one_line(err))
                return EXIT_BAD_INPUT
            except Exception as err:  # a bug: still one line, and no output written
                error_line(f"internal error: {type(err).__name__}: {one_line(err)}")
                return EXIT_INTERNAL
        except (Interrupted, KeyboardInterrupt) as err:
            error_line("interrupted")
            return getattr(err, "exit_status", 128 + int(signal.SIGINT))
    finally:
        _restore_signals(previous)
