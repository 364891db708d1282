"""Which way a rig faces: the one reading of its turn about Z (also needed by the holders).

The physics always runs toward its own +x.  A rig as built faces world +X; turned round (180 deg
about Z) it faces -X and world x = -physics x.  Any other rotation out of the X-Z swing plane is
refused.
"""
from __future__ import annotations

import math

from .errors import BrachiationError


def facing(rig) -> float:
    """+1.0 when the rig swings toward world +X (as built), -1.0 when it is turned round
    (rotated 180 deg about Z) and swings toward -X.  The physics always runs toward its own +x:
    world x = facing * physics x, and the holders are taken in the order the rig faces.  Any
    other rotation out of the X-Z swing plane raises BrachiationError."""
    y = float(rig.matrix_basis.to_3x3().normalized().col[1][1])
    if abs(abs(y) - 1.0) > 1e-6:
        raise BrachiationError(
            f"rig '{rig.name}' is rotated out of the swing plane: the swing plane is world X-Z; "
            "clear the X rotation and set Z to 0 (swing toward +X) or 180 deg (toward -X)")
    return 1.0 if y > 0.0 else -1.0


def face(rig, direction: float) -> None:
    """Euler XYZ with the rig's turn about Z (0 or 180 deg) and no X rotation, keeping Y."""
    y = float(rig.rotation_euler[1]) if rig.rotation_mode == 'XYZ' else 0.0
    rig.rotation_mode = 'XYZ'
    rig.rotation_euler = (0.0, y, 0.0 if direction > 0 else math.pi)
