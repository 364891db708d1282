"""The command line's files: inputs never written, outputs written all together or not at all.

- :func:`check_distinct`: no output is an input, and no two outputs are one file, compared by
  real path (symbolic links resolved) and by file identity (``os.path.samefile``: hard links).
- :func:`check_output`: before any work, an output's name and folder (can a file be written
  there?).
- :func:`temp_path` / :class:`OutputSet`: each output is written to a temporary file in its own
  folder; :meth:`OutputSet.commit` then moves them all into place: either every output is
  replaced or none is (the old files are put back when a move fails, or when SIGINT / SIGTERM
  arrives meanwhile), and no temporary file is left behind in any case.

No bpy here.
"""
from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from typing import Dict, Iterator, List, Optional, Tuple

from .command import UsageError, check_interrupted
from .errors import BrachiationError

_SIGNALS = {signal.SIGINT, signal.SIGTERM}


class OutputError(BrachiationError):
    """An output could not be put in place (then none was)."""


@contextlib.contextmanager
def held_signals() -> Iterator[List[int]]:
    """SIGINT and SIGTERM held back for a few system calls that must not be cut in two (e.g.
    creating a temporary file and noting its name, or moving the outputs into place); yields the
    list of the signals that arrived meanwhile, and delivers them again on exit.

    Two layers, since blocking alone does not hold a signal back in a process with other
    threads (Blender has them: the kernel hands a process's signal to any thread that does not
    block it, and Python then runs its handler in the main thread at once): in the main thread
    the Python handlers are replaced by one that only notes the signal, and the signals are
    blocked in this thread as well."""
    pending: List[int] = []
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for signum in _SIGNALS:
            handlers[signum] = signal.signal(signum, lambda n, _f: pending.append(n))
    mask = hasattr(signal, "pthread_sigmask")
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS) if mask else None
    try:
        yield pending
    finally:
        if mask:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)  # (a blocked one is delivered now)
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        if pending:
            signal.raise_signal(pending[0])  # to the handler that was in place before


def write_atomic(path: str, data) -> None:
    """Write ``data`` (str: UTF-8 text as it is; or bytes) to ``path`` through a temporary file
    in the same folder, moved into place in one step, with SIGINT and SIGTERM held back
    meanwhile (a small file: a signal then arrives before the temporary file exists or after it
    is in place, never between, where it would leave the temporary file behind; the batch's
    Ctrl+C test caught that window)."""
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with held_signals():
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "wb") as handle:
                handle.write(payload)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; an output is an ordinary file
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def _same_file(a: str, b: str) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def check_distinct(inputs: Dict[str, Optional[str]], outputs: Dict[str, Optional[str]]) -> None:
    """UsageError when an output would overwrite an input or another output.  ``inputs`` and
    ``outputs`` map an option name (``--spec``) to its path (None: not given)."""
    ins = [(k, v) for k, v in inputs.items() if v]
    outs = [(k, v) for k, v in outputs.items() if v]
    for i, (out_opt, out) in enumerate(outs):
        for in_opt, path in ins:
            if _same_file(out, path):
                raise UsageError(f"{out_opt} {out}: is the input {in_opt} {path} (the same file): "
                                 "an output must not overwrite an input")
        for other_opt, other in outs[:i]:
            if _same_file(out, other):
                raise UsageError(f"{out_opt} {out} and {other_opt} {other} are the same file: "
                                 "every output needs its own file")


def check_output(option: str, path: str, suffix: str) -> None:
    """UsageError naming ``option`` when ``path`` has the wrong suffix, is a folder, or its
    folder cannot take a new file (checked before the possibly long run)."""
    if not path.lower().endswith(suffix):
        raise UsageError(f"{option} {path}: expected a {suffix} file name")
    if os.path.isdir(path):
        raise UsageError(f"{option} {path}: is a directory")
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with held_signals():
            fd, probe = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", dir=os.path.dirname(path))
            os.close(fd)
            os.unlink(probe)
    except OSError as err:
        raise UsageError(f"{option} {path}: cannot write there ({err.strerror or err})") from None


def temp_path(path: str, suffix: str) -> str:
    """A fresh hidden file name in ``path``'s folder, ending in ``suffix`` (not created: the
    writer, e.g. Blender, creates it)."""
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    with held_signals():
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=suffix, dir=folder)
        os.close(fd)
        os.unlink(tmp)
    return tmp


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


class OutputSet:
    """The outputs of one command, written to temporary files first.

    ``tmp = outputs.add(final_path, suffix)`` names the temporary file to write; when every file
    is written, :meth:`commit` moves them into place together.  Used as a context manager it
    removes whatever temporary file is left (a failure, an interruption), also Blender's
    ``.blend1`` backups of them, should it have made one.
    """

    def __init__(self) -> None:
        self.pairs: List[Tuple[str, str]] = []  # (temporary, final)
        self.options: Dict[str, str] = {}  # final -> its option (--out), for messages

    def add(self, final: str, suffix: str, option: str = "") -> str:
        tmp = temp_path(final, suffix)
        self.pairs.append((tmp, final))
        self.options[final] = option
        return tmp

    def __enter__(self) -> "OutputSet":
        return self

    def __exit__(self, *exc) -> None:
        self.cleanup()

    def cleanup(self) -> None:
        with held_signals():
            for tmp, _final in self.pairs:
                _remove(tmp)
                _remove(tmp + "1")

    def commit(self) -> None:
        """Move every temporary file to its final name: all or none.  An existing final file is
        first moved aside (a hidden name in its folder) and put back if a later move fails or a
        SIGINT / SIGTERM arrives during the commit (the signals are held back meanwhile, and
        delivered afterwards); the old files are removed only once every new one is in place."""
        check_interrupted()  # (a signal that Blender's C code swallowed while writing)
        for tmp, final in self.pairs:
            if not os.path.isfile(tmp):
                raise OSError(f"the output {final} was not written (no {tmp})")
        placed: List[str] = []
        aside: List[Tuple[str, str]] = []  # (old file's hidden name, final)
        with held_signals() as pending:
            final = ""
            try:
                for tmp, final in self.pairs:
                    if os.path.lexists(final):
                        backup = temp_path(final, ".old")
                        os.replace(final, backup)
                        aside.append((backup, final))
                    os.replace(tmp, final)
                    placed.append(final)
                interrupted = bool(pending) or (hasattr(signal, "sigpending")
                                                and bool(signal.sigpending() & _SIGNALS))
            except OSError as err:
                self._roll_back(placed, aside)
                option = self.options.get(final, "")
                raise OutputError(f"{option + ' ' if option else ''}{final}: cannot put the new file "
                                  f"in place ({err.strerror or err}); no output was replaced") from None
            except BaseException:
                self._roll_back(placed, aside)
                raise
            if interrupted:  # the handler raises once the signals are let through
                self._roll_back(placed, aside)
            else:
                for backup, _final in aside:
                    _remove(backup)

    @staticmethod
    def _roll_back(placed: List[str], aside: List[Tuple[str, str]]) -> None:
        for final in placed:
            _remove(final)
        for backup, final in aside:
            os.replace(backup, final)
