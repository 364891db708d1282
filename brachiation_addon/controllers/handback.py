"""Hand-back (issue 9): re-simulate the animator's edited torque keys of a mid-level bake, then
hand back to the mid-level controller, which re-bakes the keys after the edit
(:mod:`..handback_bake`, :mod:`physics.handback`).

The animator's curves play open loop (the paper's low level, nothing added) from the key before
the first edited key to the key after the last one; from there the controller takes over from
the re-simulated state, with the memory of the motion that happened, so the rest of the row is
still crossed.  The edited keys keep exactly their values; the keys after the hand-back are the
controller's, re-baked key-synchronously (they are what the physics applied).  The combination
``mid-handback`` bakes Mid level, applies the edits, and runs this.
"""
from __future__ import annotations

import json
from typing import Dict, List

from ..handback_bake import HandbackRun, results_lines as _lines
from ..midlevel_bake import torque_keys_section
from . import mid as mid_controller
from .base import Controller

REPORT_KEY = "brachiation_refine"


def make_source(scene, rig, problem, step_times_s) -> HandbackRun:
    return HandbackRun(scene, rig, lambda sc, rg, pb: mid_controller.make_source(sc, rg, pb, None))


def summary(run: HandbackRun) -> Dict[str, object]:
    rep = run.report
    run.rig[REPORT_KEY] = json.dumps(rep)  # the Results panel's lines
    return dict(stop_reason=("hand-back at frame %.0f" % rep["handback_frame"]) if rep.get("handback")
                else ("no edit" if not rep.get("edited") else "animator's curves to the end"),
                torque_keys=sum(len(c) for c in run.curves.values()), torque_fit_error_nm=0.0,
                all_holders_reached=bool(rep.get("all_holders_grasped", True)),
                refine=rep)


def report(rig, result) -> Dict[str, object]:
    p = result.problem
    return {"handback": result.source.report,
            "torque_keys": torque_keys_section(rig, p.frame_start, p.fps)}


def results_lines(r) -> List[str]:
    rig = r.id_data
    try:
        rep = json.loads(rig.get(REPORT_KEY, "{}"))
    except ValueError:
        return []
    return _lines(rep) if rep else []


def message(s) -> str:
    rep = s.get("refine", {})
    if not rep.get("edited"):
        return "Hand-back: no key edited; the bake's motion stands"
    lost = [h["holder"] for h in rep["holders"] if not h["grasped_after"]]
    where = (f"controller from frame {rep['handback_frame']:.0f}" if rep["handback"]
             else "animator's curves to the end")
    return (f"Hand-back: animator's curves from frame {rep['resume_frame']:.0f}, {where}; "
            + ("every holder grasped" if not lost else
               f"holders {', '.join(map(str, lost))} NOT grasped (undo restores the bake)"))


CONTROLLER = Controller(
    name="handback", label="Hand-back", number=5, make_source=make_source, resumable=True,
    writes_torque_keys=True, summary=summary, report=report, results_lines=results_lines,
    message=message,
    description="Re-simulate edited mid-level torque keys: the animator's curves through the "
                "edited stretch, then the mid-level controller takes back over and re-bakes the "
                "keys after it")
