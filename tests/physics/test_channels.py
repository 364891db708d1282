"""The output-channel table (brachiation_addon/channels.py) is bpy-free and gives every channel
per sample in its unit, from a real simulation."""
import math

import numpy as np

import physics
from brachiation_addon import channels


def _swing():
    sim = physics.Simulator(physics.PrimateParams(), physics.HolderLayout(((0.0, 0.0), (0.9, 0.0))),
                            start=physics.StartState(theta_h_deg=-40.0))
    return sim.run(None, 0.5, sample_dt_s=1 / 24)


def test_every_channel_once_with_its_unit():
    traj = _swing()
    values = channels.output_values(traj)
    names = [c.name for c in channels.CHANNELS]
    assert len(names) == len(set(names)) == len(values)
    n = len(traj.time_s)
    assert all(np.asarray(v).shape == (n,) for v in values.values())
    assert np.allclose(values["theta_h_deg"], traj.theta_h_rad * 180.0 / math.pi)
    assert np.allclose(values["shoulder_R_rate_deg_s"], np.degrees(traj.qvel[:, 4]))
    assert np.allclose(values["torque_L_nm"], 0.0)  # a free swing
    assert abs(values["theta_h_deg"][0] + 40.0) < 1e-6
    assert np.array_equal(values["holding_holder"], np.zeros(n))


def test_state_labels_refine_the_state_code():
    traj = _swing()
    labels = ["SFD-U"] * len(traj.time_s)
    codes = channels.output_values(traj, labels)["state_code"]
    assert channels.STATE_CODES["SFD-U"] == 2 and np.all(codes == 2)
    assert channels.BY_NAME["state_code"].interpolation == 'CONSTANT'
