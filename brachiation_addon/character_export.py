"""Export a baked character with Blender's own exporters: glTF 2.0 (io_scene_gltf2, game
pipelines) and FBX (io_scene_fbx, film and game pipelines).

What goes out: the character armature and the meshes it deforms
(:func:`character.character_meshes`), with the character's active action (the bake) sampled
over its keyed frames.  The bind constraints are muted while exporting (the exporters sample
the evaluated pose, so a live binding would export the rig-driven pose instead of the keys),
and the selection, the scene's frame range and the binding's ``live`` setting are restored
after.  FBX curves are written unsimplified (``bake_anim_simplify_factor=0``) and without leaf
bones, so that a re-import gives the same motion; glTF keeps its lossless redundant-key removal
and exports the scene's animation of the selected objects (``export_animation_mode='SCENE'``:
with 'ACTIVE_ACTIONS' the exporter of bpy 4.2 also wrote an animation of the armature's own
node, and the re-imported character was 2 m off; 'SCENE' re-imports within 1.4e-6 m on 4.2,
4.5 and 5.0).  Blender's FBX importer shifts the animation by its *Animation Offset* (1 frame by
default): import with 0 to get the same frame numbers.
"""
from __future__ import annotations

import os
from typing import Tuple

import bpy
import numpy as np

from . import compat
from .character import character_meshes
from .errors import BrachiationError
from .fcurve_io import read_keys

FORMATS = ('GLB', 'GLTF_SEPARATE', 'FBX')
EXTENSIONS = {'GLB': ".glb", 'GLTF_SEPARATE': ".gltf", 'FBX': ".fbx"}


def _keyed_range(character) -> Tuple[int, int]:
    frames = [read_keys(fc)[0] for fc in compat.fcurves_of(character)
              if fc.data_path.startswith("pose.bones[") and len(fc.keyframe_points)]
    if not frames:
        raise BrachiationError(f"character '{character.name}' has no bone keys to export: "
                               "Bake to Character first")
    allf = np.concatenate(frames)
    return int(np.floor(allf.min())), int(np.ceil(allf.max()))


def export_character(scene, character, filepath: str, fmt: str = 'GLB') -> str:
    """Write ``character`` (and its meshes) with its baked action to ``filepath`` as ``fmt``
    ('GLB', 'GLTF_SEPARATE' or 'FBX'); returns the path written.  BrachiationError names
    the problem."""
    if fmt not in FORMATS:
        raise BrachiationError(f"export: format {fmt!r} is not one of {', '.join(FORMATS)}")
    if character is None or character.type != 'ARMATURE':
        raise BrachiationError("export: pick the character armature")
    if scene.objects.get(character.name) != character:
        raise BrachiationError(f"export: '{character.name}' is not in scene '{scene.name}'")
    frame_start, frame_end = _keyed_range(character)
    ext = EXTENSIONS[fmt]
    if not filepath.lower().endswith(ext):
        filepath += ext
    directory = os.path.dirname(os.path.abspath(filepath))
    if not os.path.isdir(directory):
        raise BrachiationError(f"export: folder '{directory}' does not exist")
    objs = [character] + [o for o in character_meshes(character) if scene.objects.get(o.name) == o]
    view_layer = scene.view_layers[0]
    selected = [o for o in view_layer.objects if o.select_get(view_layer=view_layer)]
    active = view_layer.objects.active
    s = character.brachiation_character
    live = s.live
    old_range = (scene.frame_start, scene.frame_end, scene.frame_current)
    try:
        if s.is_bound and live:
            s.live = False
        for o in selected:
            o.select_set(False, view_layer=view_layer)
        for o in objs:
            o.select_set(True, view_layer=view_layer)
        view_layer.objects.active = character
        scene.frame_start, scene.frame_end = frame_start, frame_end
        with bpy.context.temp_override(scene=scene, view_layer=view_layer, active_object=character,
                                       object=character, selected_objects=objs):
            if fmt == 'FBX':
                result = bpy.ops.export_scene.fbx(
                    filepath=filepath, use_selection=True, object_types={'ARMATURE', 'MESH'},
                    add_leaf_bones=False, bake_anim=True, bake_anim_use_all_bones=True,
                    bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
                    bake_anim_force_startend_keying=True, bake_anim_step=1.0,
                    bake_anim_simplify_factor=0.0)
            else:
                result = bpy.ops.export_scene.gltf(
                    filepath=filepath, export_format=fmt, use_selection=True,
                    export_animations=True, export_animation_mode='SCENE',
                    export_frame_range=True, export_anim_slide_to_zero=False)
    except RuntimeError as err:
        raise BrachiationError(f"export of '{character.name}' as {fmt} failed: {err}") from None
    finally:
        scene.frame_start, scene.frame_end = old_range[0], old_range[1]
        scene.frame_set(old_range[2])
        for o in objs:
            o.select_set(False, view_layer=view_layer)
        for o in selected:
            o.select_set(True, view_layer=view_layer)
        view_layer.objects.active = active
        if s.is_bound and s.live != live:
            s.live = live
    if 'FINISHED' not in result or not os.path.isfile(filepath):
        raise BrachiationError(f"export of '{character.name}' as {fmt} did not finish: {result}")
    return filepath
