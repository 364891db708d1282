"""The character's share of a bake (issue 13): the demo row (demo/demo_spec.json, the pumping gait's
traverse of six holders, frames 1..529) baked on the rig, then the gibbon character built,
bound and baked (*Add Gibbon Character* + *Bake to Character*).  Prints both CPU times of the
calling thread (``time.thread_time``: robust to a shared machine) and their ratio; target: the
character adds at most 50 % to the bake.  Also prints the palm's largest distance from the
holder at any held frame.

Run: ``make bench`` (all benches) or ``.venv/bin/python bench/bench_character.py``.
"""
from __future__ import annotations

import importlib
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
REPO_ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
from bench_bake import _enable_extension  # noqa: E402

MODULE = "bl_ext.dev.brachiation"
RATIO_TARGET = 0.5


def main() -> None:
    bpy = _enable_extension()
    spec_mod = importlib.import_module(f"{MODULE}.brachiation_addon.spec")
    bake = importlib.import_module(f"{MODULE}.brachiation_addon.bake")
    character = importlib.import_module(f"{MODULE}.brachiation_addon.character")
    gibbon = importlib.import_module(f"{MODULE}.brachiation_addon.gibbon")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    spec = spec_mod.load_spec(str(REPO_ROOT / "demo" / "demo_spec.json"), "mid")
    rig = spec_mod.build_scene(scene, spec)
    rig.brachiation.mid.gait = "pumping"  # (the 19.6 s row measured before the default changed)
    t0 = time.thread_time()
    result = bake.simulate_and_bake(scene, rig, "mid")
    t1 = time.thread_time()
    g = gibbon.build_gibbon(scene, rig)
    info = character.bake_to_character(scene, g)
    t2 = time.thread_time()
    ratio = (t2 - t1) / (t1 - t0)
    print(f"   demo row bake (mid, frames {result.problem.frame_start}..{int(result.frames[-1])}, "
          f"holders reached {result.summary['holders_reached']}): {t1 - t0:.2f} s CPU")
    print(f"   gibbon build + bind + Bake to Character ({info.frames.size} frames): "
          f"{t2 - t1:.2f} s CPU = {100 * ratio:.0f} % of the bake (target <= "
          f"{100 * RATIO_TARGET:.0f} %) {'OK' if ratio <= RATIO_TARGET else 'OVER'}")
    print(f"   palm on the holder within {info.palm_holder_error_m:.2e} m at "
          f"{sum(v.size for v in info.held_frames.values())} held hand-frames")


if __name__ == "__main__":
    main()
