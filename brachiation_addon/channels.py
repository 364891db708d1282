"""The state output channels: one table (name, label, value per trajectory sample, unit
conversion included) that the bake keys as F-curves ``brachiation.out.<name>``, the
``rig.brachiation.out`` properties mirror, and the report's per-frame series reads.

bpy-free.  Angles are in degrees, E_P and the COM height relative to the held holder.  To add
an output: one :class:`Channel` line here (the property, the F-curve and the report follow).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Optional, Sequence

import numpy as np

#: the output channels' data path prefix on the rig (``brachiation.out.<name>``)
OUT_PATH = "brachiation.out."

#: Controller states of the per-frame state output ``state_code`` (code, label).
STATE_LEGEND = [(0, "none"), (1, "SFD"), (2, "SFD-U"), (3, "SFD-L"), (4, "SFU"), (5, "SBD"),
                (6, "SBU"), (7, "GRP"), (8, "HANG")]
STATE_CODES = {label: code for code, label in STATE_LEGEND}
STATE_CODES[""] = 0

_deg = np.degrees


def state_codes(labels: Sequence[str]) -> np.ndarray:
    return np.array([STATE_CODES.get(str(x), 0) for x in labels], dtype=float)


@dataclass(frozen=True)
class Channel:
    name: str
    label: str
    #: values per sample: ``values(trajectory)``
    values: Callable[[object], np.ndarray]
    #: 'LINEAR' for a quantity, 'CONSTANT' for an index or a code
    interpolation: str = 'LINEAR'


CHANNELS = (
    Channel("kinetic_energy_j", "E_K (J)", lambda t: t.kinetic_energy_j),
    Channel("potential_energy_j", "E_P (J, relative to the held holder)", lambda t: t.potential_energy_j),
    Channel("total_energy_j", "Total Energy (J)", lambda t: t.total_energy_j),
    Channel("com_height_m", "COM Height (m, relative to the held holder)", lambda t: t.com_height_m),
    Channel("d_gt_m", "D_gt (m)", lambda t: t.d_gt_m),
    Channel("theta_h_deg", "theta_h (deg)", lambda t: _deg(t.theta_h_rad)),
    Channel("alpha_deg", "alpha (deg)", lambda t: _deg(t.alpha_rad)),
    Channel("gamma_deg", "gamma (deg)", lambda t: _deg(t.gamma_rad)),
    Channel("shoulder_L_deg", "Left Shoulder (deg)", lambda t: _deg(t.qpos[:, 3])),
    Channel("shoulder_R_deg", "Right Shoulder (deg)", lambda t: _deg(t.qpos[:, 4])),
    Channel("trunk_rate_deg_s", "Trunk Angular Velocity (deg/s)", lambda t: _deg(t.qvel[:, 2])),
    Channel("shoulder_L_rate_deg_s", "Left Shoulder Velocity (deg/s)", lambda t: _deg(t.qvel[:, 3])),
    Channel("shoulder_R_rate_deg_s", "Right Shoulder Velocity (deg/s)", lambda t: _deg(t.qvel[:, 4])),
    Channel("trunk_acc_deg_s2", "Trunk Angular Acceleration (deg/s^2)", lambda t: _deg(t.qacc[:, 2])),
    Channel("shoulder_L_acc_deg_s2", "Left Shoulder Acceleration (deg/s^2)", lambda t: _deg(t.qacc[:, 3])),
    Channel("shoulder_R_acc_deg_s2", "Right Shoulder Acceleration (deg/s^2)", lambda t: _deg(t.qacc[:, 4])),
    Channel("torque_L_nm", "Applied Left Torque (N m)", lambda t: t.torque_nm[:, 0]),
    Channel("torque_R_nm", "Applied Right Torque (N m)", lambda t: t.torque_nm[:, 1]),
    Channel("actuator_work_j", "Actuator Work (J, cumulative)", lambda t: t.actuator_work_j),
    Channel("holding_holder", "Held Holder (index, -1 none)",
            lambda t: np.asarray(t.holding_holder, dtype=float), 'CONSTANT'),
    Channel("state_code", "Controller State (code, see State)", lambda t: state_codes(t.state), 'CONSTANT'),
)

#: (name, label) of every channel, in the table's order.
OUTPUT_CHANNELS = [(c.name, c.label) for c in CHANNELS]
BY_NAME = {c.name: c for c in CHANNELS}


def output_values(traj, labels: Optional[Sequence[str]] = None) -> Dict[str, np.ndarray]:
    """Per-sample values of every channel.  ``labels`` (per sample) refine the trajectory's
    controller states for ``state_code`` (the mid level's SFD-U / SFD-L)."""
    values = {c.name: c.values(traj) for c in CHANNELS}
    if labels is not None:
        values["state_code"] = state_codes(labels)
    return values
