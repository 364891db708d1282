"""The one error type the extension raises for bad scene input.

Operators catch it and show its message (``self.report({'ERROR'}, str(err))``); the headless
command prints it as its one-line reason.  Messages name the offending object, setting, channel
or frame so that the animator knows what to fix.
"""


class BrachiationError(Exception):
    """Bad or missing input in the scene (no rig, a deleted holder, a NaN torque key, ...)."""
