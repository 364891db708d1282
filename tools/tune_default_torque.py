"""Re-tune ``brachiation_addon.torque.DEFAULT_KEYS`` against the current physics.

The default torque curve is open loop, so a change in the physics (solver settings, limits) can
move the swing enough to miss the holder.  This searches the ten key values (5 per shoulder,
Bezier, as the extension writes them) with Nelder-Mead for a grasp of holder 1 in the default
scene (Add Holders + Add Primate defaults) that also holds under small perturbations (timestep
0.002 / 0.001 s, start angle +-1 deg), and prints the keys to paste into torque.py.

    .venv/bin/python tools/tune_default_torque.py [MAX_EVALS]
"""
import os
import pathlib
import sys
import tempfile

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="brachiation_tune_")
import bpy  # noqa: E402
import addon_utils  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parent.parent
parent = tempfile.mkdtemp(prefix="brachiation_tune_repo_")
os.symlink(REPO, os.path.join(parent, "brachiation"), target_is_directory=True)
bpy.context.preferences.extensions.repos.new(name="tune", module="tune", custom_directory=parent,
                                             source='USER')
addon_utils.enable("bl_ext.tune.brachiation", default_set=True, handle_error=None)
from bl_ext.tune.brachiation.brachiation_addon import bake, rig as rig_mod, torque  # noqa: E402

TIMES_S = [0.0, 0.3, 0.6, 0.9, 1.2]
VARIANTS = [(0.002, 0.0), (0.001, 0.0), (0.002, 1.0), (0.002, -1.0)]  # (timestep_s, d theta_h)


def main(max_evals: int) -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 41
    bpy.ops.brachiation.add_holders()
    bpy.ops.brachiation.add_primate()
    rig = rig_mod.find_rig(scene)
    s = rig.brachiation
    theta0 = s.start.theta_h_deg

    def keys(x):
        x = np.round(x, 1)
        return {"holding": list(zip(TIMES_S, x[:5])), "grasping": list(zip(TIMES_S, x[5:]))}

    def cost(x):
        torque.add_default_torque_curve(rig, 1, 24.0, replace=True, keys=keys(x))
        total = 0.0
        for dt, dth in VARIANTS:
            s.sim.timestep_s, s.start.theta_h_deg = dt, theta0 + dth
            try:
                tr = bake.simulate(scene, rig, "low")[0]
            except Exception:
                total += 10.0
                continue
            grasps = [e for e in tr.events if e.type == "grasp" and e.holder == 1]
            if grasps:
                total -= 1.0 + 0.1 * (2.0 - grasps[0].palm_speed_m_s)
            else:
                d = tr.d_gt_m
                v = np.linalg.norm(tr.palm_vel_m_s[:, 1], axis=1)
                total += float(np.nanmin(np.where(np.isfinite(d), d + 0.05 * np.maximum(v - 1, 0), 10)))
        s.sim.timestep_s, s.start.theta_h_deg = 0.002, theta0
        return total / len(VARIANTS)

    x0 = np.array([v for role in ("holding", "grasping") for _, v in torque.DEFAULT_KEYS[role]])
    print("current keys:", round(cost(x0), 4), flush=True)
    best = minimize(cost, x0, method="Nelder-Mead",
                    options=dict(maxfev=max_evals, xatol=0.05, fatol=1e-4))
    print("best:", round(best.fun, 4), "(below -1: every variant grasps)")
    for role, ks in keys(best.x).items():
        print(f'    "{role}": {[(t, float(v)) for t, v in ks]},')


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 400)
