"""The one error type the extension raises for bad scene input, and reading the JSON files it takes.

Operators catch it and show its message (``self.report({'ERROR'}, str(err))``); the headless
command prints it as its one-line reason.  Messages name the offending object, setting, channel
or frame so that the animator knows what to fix.
"""
import json

#: JSON input (SPEC.json, REFINE.json) nests at most this deep; deeper is refused by name (the
#: files need 4 levels; Python's own limit would otherwise end in a RecursionError).
MAX_JSON_DEPTH = 32


class BrachiationError(Exception):
    """Bad or missing input in the scene (no rig, a deleted holder, a NaN torque key, ...)."""


class SpecError(BrachiationError):
    """SPEC.json is malformed; the message names the offending field (spec.py, character_spec.py)."""


def json_depth_exceeds(value, limit: int = MAX_JSON_DEPTH) -> bool:
    """True when ``value`` (decoded JSON) nests objects / lists deeper than ``limit``."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            if depth > limit:
                return True
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, depth + 1) for child in children)
    return False


def read_json_file(path: str, label: str, error: type = BrachiationError):
    """The decoded JSON at ``path``; ``error`` (a BrachiationError) with one line naming
    ``label`` and the file when it cannot be read, is not UTF-8 text, is not JSON, or nests
    deeper than :data:`MAX_JSON_DEPTH`."""
    try:
        with open(path, "rb") as handle:
            raw = handle.read()
    except OSError as err:
        raise error(f"{label}: cannot read {path}: {err.strerror or err}") from None
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise error(f"{label}: {path} is UTF-16 text (it starts with a UTF-16 byte order mark); "
                    "JSON files must be UTF-8")
    if b"\x00" in raw:
        raise error(f"{label}: {path} has NUL bytes (UTF-16 or binary?); JSON files must be "
                    "UTF-8 text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{label}: {path} is not UTF-8 text (byte {err.start}: {err.reason}); "
                    "JSON files must be UTF-8") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise error(f"{label}: {path} is not valid JSON: {err.msg} at line {err.lineno} "
                    f"column {err.colno}") from None
    except RecursionError:
        raise error(f"{label}: {path} nests deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise error(f"{label}: {path} is not valid JSON: {' '.join(str(err).split())}") from None
    if json_depth_exceeds(data):
        raise error(f"{label}: {path} nests deeper than {MAX_JSON_DEPTH} levels")
    return data
