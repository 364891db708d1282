"""compat (animation API across 4.2 / 4.4+ / 5.0) and fcurve_io (bulk keys)."""
import bpy
import numpy as np
import pytest


def test_ensure_find_remove_fcurves(mods, empty_scene):
    c = mods.compat
    ob = bpy.data.objects.new("E", None)
    empty_scene.collection.objects.link(ob)
    assert c.fcurves_of(ob) == [] and c.find_fcurve(ob, "location", 0) is None
    fc = c.ensure_fcurve(ob, "location", 2, "My Group")
    assert c.ensure_fcurve(ob, "location", 2, "My Group") == fc          # idempotent
    other = c.ensure_fcurve(ob, '["my_prop"]', 0, "My Group")
    assert fc.group.name == "My Group" and other.group == fc.group      # one group, reused
    assert {(f.data_path, f.array_index) for f in c.fcurves_of(ob)} == {("location", 2), ('["my_prop"]', 0)}
    c.remove_fcurve(ob, fc)
    assert c.find_fcurve(ob, "location", 2) is None and len(c.fcurves_of(ob)) == 1
    if c.HAS_SLOTS:
        assert ob.animation_data.action_slot is not None


def test_fcurves_of_an_object_keyed_the_usual_way(mods, empty_scene):
    ob = bpy.data.objects.new("K", None)
    empty_scene.collection.objects.link(ob)
    ob.keyframe_insert("location", index=0, frame=3)
    fc = mods.compat.find_fcurve(ob, "location", 0)
    assert fc is not None and len(fc.keyframe_points) == 1
    # Our F-curves land in the same action/slot as Blender's own keying.
    mine = mods.compat.ensure_fcurve(ob, "location", 1)
    assert len(mods.compat.fcurves_of(ob)) == 2 and mine.id_data == ob.animation_data.action


def test_write_and_read_keys(mods, empty_scene):
    io = mods.fcurve_io
    ob = bpy.data.objects.new("W", None)
    empty_scene.collection.objects.link(ob)
    fc = mods.compat.ensure_fcurve(ob, "location", 0)
    frames = np.arange(1, 201, dtype=float)
    values = np.sin(frames / 10.0)
    io.write_keys(fc, frames, values, interpolation='LINEAR')
    f, v = io.read_keys(fc)
    assert f == pytest.approx(frames) and v == pytest.approx(values, abs=1e-6)
    assert {kp.interpolation for kp in fc.keyframe_points} == {'LINEAR'}
    assert io.sample_fcurve(fc, [10.5]) == pytest.approx([(values[9] + values[10]) / 2], abs=1e-6)
    io.write_keys(fc, [300.0], [2.0], interpolation='CONSTANT', replace=False)  # append
    assert len(fc.keyframe_points) == 201 and fc.keyframe_points[-1].interpolation == 'CONSTANT'
    assert fc.keyframe_points[0].interpolation == 'LINEAR'
    io.write_keys(fc, [1.0, 5.0], [0.0, 1.0], interpolation='BEZIER')           # replace
    assert len(fc.keyframe_points) == 2
    with pytest.raises(ValueError, match="non-finite"):
        io.write_keys(fc, [1.0], [float("nan")])
