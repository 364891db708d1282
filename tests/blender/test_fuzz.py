"""Issue 14: property-based fuzzing of SPEC.json and REFINE.json (Hypothesis).

Random JSON values and structures put in place of each field of valid specs and refinements
never give an internal error: the parsers return a valid result or raise their named error
(SpecError / RefineError, the command's exit status 2).  The parsers run in-process for speed
(at least 2,000 generated cases each); a valid spec is then built into a scene and read back as
the bake reads it (values Blender cannot hold would fail there), and a valid refinement is
applied to real torque curves.  A few generated cases go through the command line (the
registered handler) and bake a short clip: exit status 0 or 2, never 1.
"""
import copy
import json
import math
import os
import pathlib
import tempfile
import time

import bpy
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
CASES = 2000

#: Valid bases: the low-level demo, a mid-level and a high-level spec (short clips).
with open(REPO_ROOT / "demo" / "low_spec.json", encoding="utf-8") as _handle:
    LOW = dict(json.load(_handle), frame_end=13)
MID = dict(copy.deepcopy(LOW), controller={"type": "mid", "swing_budget": 2, "settle_s": 0.2})
HIGH = dict(copy.deepcopy(LOW), controller={"type": "high", "seed": 1, "population": 8,
                                            "threads": 1, "time_budget_s": 5.0})
BASES = [LOW, MID, HIGH]

#: Numbers at every scale, with the edges: zero, signs, float32 and int32 limits, huge ints.
NUMBERS = st.one_of(
    st.integers(min_value=-2 ** 70, max_value=2 ** 70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 0.5, 1e-300, 1e-40, 3.4e38, 3.5e38, 1e308, 2 ** 31, 2 ** 31 - 1,
                     1_048_574, 1_048_575, 1e7, 1e-9, -0.0, 10 ** 30]),
)
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=12),
                    st.sampled_from(["L", "R", "low", "mid", "high", "free", "RK4", "BEZIER",
                                     "curves", "default", ""]))
_SHALLOW = st.one_of(SCALARS, st.lists(SCALARS, max_size=3),
                    st.dictionaries(st.text(max_size=6), SCALARS, max_size=3))
#: JSON values two levels deep (lists and objects of scalars, lists of pairs, ...): deeper
#: nesting is refused by the file reader (test_input_bounds.py)
JSON = st.one_of(_SHALLOW, st.lists(_SHALLOW, max_size=3),
                 st.dictionaries(st.text(max_size=6), _SHALLOW, max_size=3))


#: The primate parameters the rig's properties store (the others are derived from them).
STORED_PRIMATE_FIELDS = ("trunk_mass_kg", "trunk_length_m", "arm_mass_kg", "arm_length_m",
                         "torque_limit_nm", "shoulder_min_deg", "shoulder_max_deg",
                         "joint_damping_nms", "max_joint_speed_rad_s")


def _paths(value, prefix=()):
    """Every path into ``value`` (dict keys and list indices), the value's own included."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, prefix + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _paths(item, prefix + (i,))


def _mutated(base, data):
    """``base`` with one to three of its fields (or a new field) replaced or removed."""
    doc = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        paths = list(_paths(doc))
        path = paths[data.draw(st.integers(0, len(paths) - 1), label="path")]
        how = data.draw(st.integers(0, 15), label="how")  # 0: remove, 1: new field, else replace
        if not path:
            if how == 0:  # the whole document
                doc = data.draw(JSON, label="document")
                continue
            path = (data.draw(st.text(max_size=8), label="new field"),)
        elif how == 1 and isinstance(doc, dict):
            path = path[:-1] + (data.draw(st.text(max_size=8), label="new field"),)
        node = doc
        for key in path[:-1]:
            node = node[key]
        if not isinstance(node, (dict, list)):
            continue
        if how == 0 and isinstance(node, dict):
            node.pop(path[-1], None)
        elif isinstance(node, dict) or isinstance(path[-1], int) and path[-1] < len(node):
            node[path[-1]] = data.draw(JSON, label="value")
    return doc


def _run(hypothesis_test):
    """Run ``hypothesis_test``; (wall seconds, CPU seconds) it took."""
    t0, c0 = time.perf_counter(), time.process_time()
    hypothesis_test()
    return time.perf_counter() - t0, time.process_time() - c0


@pytest.mark.newest_bpy_only  # (the parsers are bpy-free; the bakes are tested below)
def test_spec_parser_fuzz(mods):
    counts = {"cases": 0, "valid": 0}
    spec_mod, errors = mods.spec, mods.errors

    @settings(max_examples=CASES, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(st.data())
    def case(data):
        counts["cases"] += 1
        doc = _mutated(data.draw(st.sampled_from(BASES), label="base"), data)
        try:
            spec = spec_mod.parse_spec(doc, None, mods.cli.controller_names())
        except errors.BrachiationError as err:
            assert str(err).startswith("spec"), err
            return
        counts["valid"] += 1
        # what Blender stores keeps the values (nothing clamped): frames, primate, holders
        assert 0 <= spec.frame_start < spec.frame_end <= mods.bounds.MAX_FRAME
        stored = [getattr(spec.primate, name) for name in STORED_PRIMATE_FIELDS]
        for value in stored + [c for p in spec.holders.positions_m for c in p]:
            assert value == 0 or mods.bounds.FLOAT32_TINY <= abs(value) <= mods.bounds.FLOAT32_MAX

    seconds = _run(case)
    print(f"spec fuzz: {counts['cases']} cases ({counts['valid']} valid) in {seconds[0]:.1f} s (CPU {seconds[1]:.1f} s)")
    assert counts["cases"] >= CASES


def test_valid_fuzzed_specs_build_and_read_back(mods):
    """Generated specs that parse are built into a scene and read back as the bake reads them
    (``problem.read_problem``): the values survive Blender's storage (float32, int32, frames)."""
    counts = {"cases": 0, "built": 0}

    @settings(max_examples=300, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(st.data())
    def case(data):
        counts["cases"] += 1
        doc = _mutated(data.draw(st.sampled_from(BASES), label="base"), data)
        try:
            spec = mods.spec.parse_spec(doc, None, mods.cli.controller_names())
        except mods.errors.BrachiationError:
            return
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        scene = bpy.context.scene
        try:
            rig = mods.spec.build_scene(scene, spec)
            problem = mods.problem.read_problem(scene, rig)
        except mods.errors.BrachiationError:
            return  # named (e.g. a timestep longer than a frame)
        counts["built"] += 1
        assert (problem.frame_start, problem.frame_end) == (spec.frame_start, spec.frame_end)
        assert problem.params.arm_length_m == pytest.approx(spec.primate.arm_length_m, rel=1e-6)
        assert problem.params.torque_limit_nm == pytest.approx(spec.primate.torque_limit_nm, rel=1e-6)

    seconds = _run(case)
    print(f"spec build fuzz: {counts['cases']} cases, {counts['built']} built in {seconds[0]:.1f} s (CPU {seconds[1]:.1f} s)")
    assert counts["built"] > 0


REFINE_BASE = {"description": "x", "edits": [{"hand": "L", "key": 1, "add_nm": 2.0},
                                             {"hand": "R", "time_s": 0.5, "set_nm": -3.0}]}


@pytest.mark.newest_bpy_only  # (the parsers are bpy-free; the bakes are tested below)
def test_refine_parser_fuzz(mods, grasp_scene):
    """Generated REFINE.json documents are parsed and applied to real torque curves: a result
    (the keys finite and within 10 x the torque limit) or a RefineError, nothing else."""
    _scene, rig, _hs = grasp_scene
    for hand in ("L", "R"):
        mods.torque.write_torque_keys(rig, hand, [1, 13, 25], [0.0, 5.0, 0.0])
    counts = {"cases": 0, "applied": 0}
    bound = 10 * rig.brachiation.primate.torque_limit_nm

    @settings(max_examples=CASES, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(st.data())
    def case(data):
        counts["cases"] += 1
        doc = _mutated(REFINE_BASE, data)
        try:
            edits = mods.refine.parse_refine(doc)
            done = mods.refine.apply_refine(rig, edits, 1, 24.0)
        except mods.errors.BrachiationError as err:
            assert str(err).startswith("refine"), err
            return
        counts["applied"] += 1
        for hand in ("L", "R"):
            fc = mods.torque.torque_fcurve(rig, hand)
            values = [kp.co[1] for kp in fc.keyframe_points]
            assert all(math.isfinite(v) and abs(v) <= bound * (1 + 1e-6) for v in values), values
        for entry in done:  # put the keys back for the next case
            kp = mods.torque.torque_fcurve(rig, entry["hand"]).keyframe_points[entry["key"]]
            dv = entry["before_nm"] - kp.co[1]
            kp.co[1] += dv
            kp.handle_left[1] += dv
            kp.handle_right[1] += dv

    seconds = _run(case)
    print(f"refine fuzz: {counts['cases']} cases ({counts['applied']} applied) in {seconds[0]:.1f} s (CPU {seconds[1]:.1f} s)")
    assert counts["cases"] >= CASES


def test_fuzzed_specs_through_the_command_line(mods, run_cli):
    """A few generated specs through the command (the registered handler): a valid one bakes
    a short clip (exit 0, the outputs written), a bad one is one named line (exit 2); never 1."""
    seen = {0: 0, 2: 0}

    @settings(max_examples=12, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.data())
    def case(data):
        base = data.draw(st.sampled_from([LOW, MID]), label="base")
        doc = _mutated(base, data) if data.draw(st.booleans(), label="mutate") else base
        with tempfile.TemporaryDirectory() as folder:
            spec = os.path.join(folder, "spec.json")
            with open(spec, "w", encoding="utf-8") as handle:
                json.dump(doc, handle)
            out = os.path.join(folder, "o")
            rc, _, err = run_cli("bake", "--spec", spec, "--out", os.path.join(out, "o.blend"),
                                 "--report", os.path.join(out, "r.json"))
            assert rc in (0, 2), err
            seen[rc] += 1
            if rc == 0:
                assert sorted(os.listdir(out)) == ["o.blend", "r.json"]
            else:
                lines = [line for line in err.splitlines() if line.strip()]
                assert len(lines) == 1 and lines[0].startswith("brachiation: error: "), lines
                assert not os.path.exists(out) or os.listdir(out) == []

    case()
    print(f"command-line fuzz: {seen[0]} baked, {seen[2]} refused")
    assert sum(seen.values()) >= 12
