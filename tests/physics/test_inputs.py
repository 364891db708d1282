"""Bad input: every invalid parameter raises ValueError naming it; divergence raises
SimulationDiverged with its time, never silent NaNs."""
import math

import numpy as np
import pytest

import physics

NAN, INF = float("nan"), float("inf")
TWO = ((0.0, 2.0), (0.8, 2.0))

PRIMATE_CASES = []
for _name in ("trunk_mass_kg", "trunk_length_m", "arm_mass_kg", "arm_length_m", "torque_limit_nm",
              "max_joint_speed_rad_s"):
    for _v in (0.0, -1.0, NAN, INF, "1.0", True):
        PRIMATE_CASES.append(({_name: _v}, _name))
for _name in ("trunk_inertia_kgm2", "arm_inertia_kgm2"):
    for _v in (0.0, -0.01, NAN, INF):
        PRIMATE_CASES.append(({_name: _v}, _name))
PRIMATE_CASES += [
    ({"trunk_com_m": -0.01}, "trunk_com_m"), ({"trunk_com_m": 0.46}, "trunk_com_m"),  # off the 0.45 m trunk
    ({"trunk_com_m": NAN}, "trunk_com_m"), ({"arm_com_m": 0.61}, "arm_com_m"), ({"arm_com_m": -1e-3}, "arm_com_m"),
    ({"arm_length_m": 0.3, "arm_com_m": 0.4}, "arm_com_m"),  # consistent alone, not together
    ({"joint_damping_nms": -0.1}, "joint_damping_nms"), ({"joint_damping_nms": NAN}, "joint_damping_nms"),
    ({"shoulder_min_deg": NAN}, "shoulder_min_deg"), ({"shoulder_max_deg": INF}, "shoulder_max_deg"),
    ({"shoulder_min_deg": 30.0, "shoulder_max_deg": 30.0}, "shoulder_min_deg"),
    ({"shoulder_min_deg": 100.0, "shoulder_max_deg": 50.0}, "shoulder_min_deg"),
    ({"shoulder_min_deg": -200.0, "shoulder_max_deg": 200.0}, "shoulder range"),
]

HOLDER_CASES = [
    ({"positions_m": ()}, "holders"),
    ({"positions_m": ((NAN, 2.0),)}, "holders[0].x_m"),
    ({"positions_m": ((0.0, 2.0), (1.0, INF))}, "holders[1].z_m"),
    ({"positions_m": ((0.0, 2.0), (1.0,))}, "holders[1]"),
    ({"positions_m": ((0.0, 2.0), (1.0, 2.0, 3.0))}, "holders[1]"),
    ({"positions_m": ((0.0, "a"),)}, "holders[0]"),
    ({"positions_m": TWO, "radius_m": 0.0}, "radius_m"),
    ({"positions_m": TWO, "radius_m": NAN}, "radius_m"),
    ({"positions_m": TWO, "start_hand": "X"}, "start_hand"),
    ({"positions_m": TWO, "start_holder": 2}, "start_holder"),
    ({"positions_m": TWO, "start_holder": -1}, "start_holder"),
    ({"positions_m": TWO, "start_holder": 0.5}, "start_holder"),
    ({"positions_m": TWO, "target_holder": 5}, "target_holder"),
    ({"positions_m": TWO, "target_holder": 0}, "target_holder"),  # the start holder
    ({"positions_m": TWO, "target_holder": 1.5}, "target_holder"),
]

SETTINGS_CASES = [
    ({"timestep_s": 0.0}, "timestep_s"), ({"timestep_s": -0.002}, "timestep_s"), ({"timestep_s": NAN}, "timestep_s"),
    ({"timestep_s": 0.05}, "timestep_s"), ({"timestep_s": True}, "timestep_s"),
    ({"integrator": "rk45"}, "integrator"), ({"integrator": None}, "integrator"),
    ({"grasp_tolerance_m": 0.0}, "grasp_tolerance_m"), ({"grasp_tolerance_m": 0.05}, "grasp_tolerance_m"),
    ({"grasp_tolerance_m": NAN}, "grasp_tolerance_m"),
    ({"grasp_max_speed_m_s": 0.0}, "grasp_max_speed_m_s"), ({"grasp_max_speed_m_s": NAN}, "grasp_max_speed_m_s"),
    ({"max_speed_rad_s": -1.0}, "max_speed_rad_s"),
    ({"release_on_grasp": "no"}, "release_on_grasp"), ({"advance_target_on_grasp": None}, "advance_target_on_grasp"),
]

START_CASES = [
    ({"theta_h_deg": NAN}, "theta_h_deg"), ({"theta_h_deg": INF}, "theta_h_deg"),
    ({"theta_h_rate_deg_s": NAN}, "theta_h_rate_deg_s"),
    ({"shoulder_deg": (180.0, 0.0, 0.0)}, "shoulder_deg"), ({"shoulder_deg": (NAN, 0.0)}, "shoulder_deg[0]"),
    ({"shoulder_deg": 180.0}, "shoulder_deg"), ({"shoulder_rate_deg_s": (0.0, INF)}, "shoulder_rate_deg_s[1]"),
]


def _ids(cases):
    return [",".join(f"{k}={v!r}" for k, v in kw.items() if k != "positions_m") or repr(kw.get("positions_m"))
            for kw, _ in cases]


@pytest.mark.parametrize("kwargs,name", PRIMATE_CASES, ids=_ids(PRIMATE_CASES))
def test_invalid_primate_params(kwargs, name):
    with pytest.raises(ValueError, match=name.replace("[", r"\[").replace("]", r"\]")):
        physics.PrimateParams(**kwargs)


@pytest.mark.parametrize("kwargs,name", HOLDER_CASES, ids=_ids(HOLDER_CASES))
def test_invalid_holders(kwargs, name):
    with pytest.raises(ValueError, match=name.replace("[", r"\[").replace("]", r"\]")):
        physics.HolderLayout(**kwargs)


@pytest.mark.parametrize("kwargs,name", SETTINGS_CASES, ids=_ids(SETTINGS_CASES))
def test_invalid_settings(kwargs, name):
    with pytest.raises(ValueError, match=name):
        physics.SimSettings(**kwargs)


@pytest.mark.parametrize("kwargs,name", START_CASES, ids=_ids(START_CASES))
def test_invalid_start(kwargs, name):
    with pytest.raises(ValueError, match=name.replace("[", r"\[").replace("]", r"\]")):
        physics.StartState(**kwargs)


def test_unknown_override_is_named():
    with pytest.raises(ValueError, match="arm_mass"):
        physics.PrimateParams().with_overrides(arm_mass=1.0)


def test_start_outside_shoulder_range_is_named():
    with pytest.raises(ValueError, match="shoulder_deg"):
        physics.Simulator(physics.PrimateParams(), physics.HolderLayout(positions_m=TWO),
                          start=physics.StartState(shoulder_deg=(250.0, 0.0)))


def test_numpy_scalars_are_valid_values():
    """Values computed with numpy (float32, int64) are numbers too: not rejected as invalid."""
    p = physics.PrimateParams(arm_mass_kg=np.float32(0.8), trunk_length_m=np.float64(0.45))
    assert p.arm_mass_kg == pytest.approx(0.8)
    h = physics.HolderLayout(positions_m=np.array(TWO), start_holder=np.int64(0), target_holder=np.int64(1))
    assert h.target == 1
    physics.SimSettings(timestep_s=np.float32(0.002))
    physics.StartState(theta_h_deg=np.float32(5.0), shoulder_deg=np.array([180.0, 0.0]))


@pytest.mark.parametrize("kwargs,name", [
    ({"duration_s": 0.0}, "duration_s"), ({"duration_s": NAN}, "duration_s"), ({"duration_s": -1.0}, "duration_s"),
    ({"duration_s": 1.0, "sample_dt_s": 0.0}, "sample_dt_s"), ({"duration_s": 1.0, "sample_dt_s": NAN}, "sample_dt_s"),
    ({"duration_s": 1.0, "torque": np.zeros((10, 2))}, "torque array"),
    ({"duration_s": 1.0, "torque": np.zeros((500, 3))}, "torque array"),
    ({"duration_s": 1.0, "torque": np.full((500, 2), NAN)}, "torque array"),
    ({"duration_s": 0.1, "torque": lambda t, sim: (NAN, 0.0)}, "NaN"),
])
def test_invalid_run_arguments(kwargs, name):
    sim = physics.Simulator(physics.PrimateParams(), physics.HolderLayout(positions_m=TWO))
    with pytest.raises(ValueError, match=name):
        sim.run(**kwargs)


@pytest.mark.parametrize("kwargs,name", [
    ({"times_s": [0.0, 1.0], "torques_nm": [[0.0, 0.0]]}, "shape"),
    ({"times_s": [0.0, 0.0], "torques_nm": [[0.0, 0.0], [1.0, 1.0]]}, "increasing"),
    ({"times_s": [0.0, NAN], "torques_nm": [[0.0, 0.0], [1.0, 1.0]]}, "times_s"),
    ({"times_s": [0.0, 1.0], "torques_nm": [[0.0, 0.0], [1.0, INF]]}, "shoulder R"),
])
def test_invalid_sampled_torque(kwargs, name):
    with pytest.raises(ValueError, match=name):
        physics.SampledTorque(np.asarray(kwargs["times_s"]), np.asarray(kwargs["torques_nm"]))


def _absurd_sim():
    params = physics.PrimateParams(torque_limit_nm=1e12)
    return physics.Simulator(params, physics.HolderLayout(positions_m=TWO))


@pytest.mark.parametrize("magnitude_nm", [1e6, 1e11], ids=["runaway", "beyond-mujoco-ctrl-max"])
@pytest.mark.parametrize("kind", ["array", "sampled", "callable"])
@pytest.mark.parametrize("sample_dt_s", [None, 1 / 24])
def test_divergence_raises_with_time(kind, sample_dt_s, magnitude_nm):
    sim = _absurd_sim()
    n = 1000
    if kind == "array":
        torque = np.tile([magnitude_nm, -magnitude_nm], (n, 1))
    elif kind == "sampled":
        torque = physics.SampledTorque(np.array([0.0, 2.0]),
                                       np.array([[magnitude_nm, -magnitude_nm], [magnitude_nm, -magnitude_nm]]))
    else:
        torque = lambda t, s: (magnitude_nm, -magnitude_nm)
    with pytest.raises(physics.SimulationDiverged) as info:
        sim.run(torque, 2.0, sample_dt_s=sample_dt_s)
    err = info.value
    assert math.isfinite(err.time_s) and 0.0 <= err.time_s <= 2.0
    assert f"t={err.time_s:.4f} s" in str(err)
    print(f"\ndiverged ({kind}, samples {sample_dt_s}): {err}")


def test_no_silent_nan_in_a_normal_run():
    sim = physics.Simulator(physics.PrimateParams(), physics.HolderLayout(positions_m=TWO))
    traj = sim.run(np.tile([5.0, -5.0], (500, 1)), 1.0, sample_dt_s=1 / 24)
    for name in ("qpos", "qvel", "qacc", "total_energy_j", "actuator_work_j"):
        assert np.all(np.isfinite(getattr(traj, name))), name
