"""The MuJoCo model of the three-link primate and its holders (paper section 3).

The trunk is the root body, on a planar joint (slide x, slide z, hinge about -y) placed at the
shoulder point; both arms hinge there (the actuated one-DOF shoulders, ``<motor>`` actuators
whose ``ctrlrange`` is the torque limit).  Each palm carries a site.  A hand's grip is a
``connect`` equality between its palm site and a mocap "grip" body, switched with
``data.eq_active``; the grip body is placed where the palm closes on the holder, so the hand
pivots freely (unactuated) about the holder.  The shoulder range of motion is a joint limit
with the same stiff solver reference as the grips, so a limit stops the arm within a fraction
of a degree instead of MuJoCo's default soft ~7 degrees.  Contacts are off: the model is planar and the
holders are reached only through the grips.  The stiff constraint settings (``solref`` = (2 dt, 1),
``solimp`` = (0.9999, 0.9999, 0.001, 0.5, 2); see "Solver parameters" in the MuJoCo documentation,
Modeling chapter) and RK4 at 2 ms, measured on this model (10 s free swing, zero torque, the start
of tests/physics/test_energy_pendulum.py): the held palm stays within 0.2 um of its grip anchor
and the total energy within 2e-5 J.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict

import mujoco

from .params import HANDS, HolderLayout, PrimateParams, SimSettings


@dataclass(frozen=True)
class ModelIndex:
    """Indices into MuJoCo arrays."""

    palm_site: Dict[str, int]
    grip_eq: Dict[str, int]
    grip_mocap: Dict[str, int]
    actuator: Dict[str, int]
    holder_site: tuple


@dataclass
class BrachiatorModel:
    model: mujoco.MjModel
    index: ModelIndex
    xml: str

    def mjcf_xml(self) -> str:
        """The model as MJCF text (loadable with ``mujoco.MjModel.from_xml_string``)."""
        return self.xml


def _fmt(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def mjcf(params: PrimateParams, holders: HolderLayout, settings: SimSettings) -> str:
    """MJCF text of the model."""
    trunk, arm = params.trunk, params.arm
    lo, hi = params.shoulder_range_rad
    tiny = 1e-6
    solref = _fmt(2.0 * settings.timestep_s, 1.0)
    solimp = "0.9999 0.9999 0.001 0.5 2"
    lines = [
        '<mujoco model="brachiator">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{settings.timestep_s!r}" integrator="{settings.integrator}" '
        f'gravity="0 0 -9.81">',
        '    <flag energy="enable" contact="disable"/>',
        '  </option>',
        '  <default><geom contype="0" conaffinity="0" density="0"/></default>',
        '  <worldbody>',
    ]
    for i, (x, z) in enumerate(holders.positions_m):
        lines.append(f'    <site name="holder{i}" pos="{_fmt(x, 0.0, z)}" size="{holders.radius_m!r}"/>')
    x0, z0 = holders.positions_m[holders.start_holder]
    for hand in HANDS:
        lines.append(f'    <body name="grip_{hand}" mocap="true" pos="{_fmt(x0, 0.0, z0)}">'
                     f'<site name="grip_{hand}" size="0.005"/></body>')
    lines += [
        '    <body name="trunk">',
        '      <joint name="root_x" type="slide" axis="1 0 0"/>',
        '      <joint name="root_z" type="slide" axis="0 0 1"/>',
        '      <joint name="trunk" type="hinge" axis="0 -1 0"/>',
        f'      <inertial pos="{_fmt(0, 0, -trunk.com_m)}" mass="{trunk.mass_kg!r}" '
        f'diaginertia="{_fmt(trunk.inertia_kgm2, trunk.inertia_kgm2, tiny)}"/>',
        f'      <geom type="capsule" fromto="{_fmt(0, 0, 0, 0, 0, -trunk.length_m)}" size="0.06"/>',
    ]
    for hand in HANDS:
        lines += [
            f'      <body name="arm_{hand}">',
            f'        <joint name="shoulder_{hand}" type="hinge" axis="0 -1 0" range="{_fmt(lo, hi)}" '
            f'solreflimit="{solref}" solimplimit="{solimp}" damping="{params.joint_damping_nms!r}"/>',
            f'        <inertial pos="{_fmt(0, 0, -arm.com_m)}" mass="{arm.mass_kg!r}" '
            f'diaginertia="{_fmt(arm.inertia_kgm2, arm.inertia_kgm2, tiny)}"/>',
            f'        <geom type="capsule" fromto="{_fmt(0, 0, 0, 0, 0, -arm.length_m)}" size="0.03"/>',
            f'        <site name="palm_{hand}" pos="{_fmt(0, 0, -arm.length_m)}" size="0.01"/>',
            '      </body>',
        ]
    lines += ['    </body>', '  </worldbody>', '  <equality>']
    for hand in HANDS:
        active = "true" if hand == holders.start_hand else "false"
        lines.append(f'    <connect name="grip_{hand}" site1="palm_{hand}" site2="grip_{hand}" '
                     f'active="{active}" solref="{solref}" solimp="{solimp}"/>')
    lines += ['  </equality>', '  <actuator>']
    for hand in HANDS:
        lim = params.torque_limit_nm
        lines.append(f'    <motor name="shoulder_{hand}" joint="shoulder_{hand}" '
                     f'ctrlrange="{_fmt(-lim, lim)}"/>')
    lines += ['  </actuator>', '</mujoco>', '']
    return "\n".join(lines)


def build_model(params: PrimateParams, holders: HolderLayout, settings: SimSettings = None) -> BrachiatorModel:
    settings = settings or SimSettings()
    xml = mjcf(params, holders, settings)
    model = mujoco.MjModel.from_xml_string(xml)
    sid = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    index = ModelIndex(
        palm_site={h: sid(f"palm_{h}") for h in HANDS},
        grip_eq={h: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"grip_{h}") for h in HANDS},
        grip_mocap={h: int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"grip_{h}")])
                    for h in HANDS},
        actuator={h: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"shoulder_{h}") for h in HANDS},
        holder_site=tuple(sid(f"holder{i}") for i in range(holders.count)),
    )
    assert model.nq == 5 and model.nv == 5, (model.nq, model.nv)
    return BrachiatorModel(model=model, index=index, xml=xml)
