"""The one error type the extension raises for bad scene input, and reading the JSON files it takes.

Operators catch it and show its message (``self.report({'ERROR'}, str(err))``); the headless
command prints it as its one-line reason.  Messages name the offending object, setting, channel
or frame so that the animator knows what to fix.
"""


class BrachiationError(Exception):
    """Bad or missing input in the scene (no rig, a deleted holder, a NaN torque key, ...)."""


def read_json_file(path: str, label: str, error: type = BrachiationError):
    """The decoded JSON at ``path``; ``error`` (a BrachiationError) with one line naming
    ``label`` and the file when it cannot be read or is not JSON."""
    import json
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except OSError as err:
        raise error(f"{label}: cannot read {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise error(f"{label}: {path} is not valid JSON: {err.msg} at line {err.lineno} "
                    f"column {err.colno}") from None
