"""A stroboscopic (onion-skin) preview of a baked swing, rendered headless with Workbench.

:func:`render_preview` poses the baked rig at a few sample frames, copies its evaluated meshes
at each (older poses paler, newest in full colour and nearest the camera), draws the centre of
mass path and the palm paths as thin curves, frames holders and paths with an orthographic
camera looking along +Y at the x-z plane (x to the right, z up), renders one Workbench image and
removes everything it added.  It needs no editor area, only scene data.

With a character bound to the rig (*Add Gibbon Character*, *Bind Character*, SPEC.json's
``character``) the preview draws the character's meshes (as baked: *Bake to Character*) in
their own colour instead of the rig's capsules, which stay hidden (the proxy), and frames the
character's poses too.

It changes the scene while it runs (render settings, hidden parts, temporary objects) and puts
back what it changed in a ``finally``; the headless command saves OUT.blend before calling it.
"""
from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

import bpy
import numpy as np

from ..physics import kinematics as kin
from .character import bound_characters, character_meshes
from .errors import BrachiationError
from .rig import facing

PREVIEW_COLLECTION = "Brachiation Preview (temporary)"
BACKGROUND_RGB = (0.96, 0.96, 0.94)
COM_PATH_RGB = (0.15, 0.15, 0.18)
FLIGHT_PATH_RADIUS = 2.5  # the COM path's thickness in flight (no hand on a holder), x its own
HOLDER_RGB = (0.10, 0.35, 0.12)
#: Pose colours per rig part (``brachiation_part``): trunk dark, left arm orange, right arm blue;
#: the palm paths use the arm colours.
PART_RGB = {"trunk": (0.30, 0.27, 0.25), "arm.L": (0.90, 0.45, 0.10), "arm.R": (0.10, 0.40, 0.90)}
PALM_PATH_RGB = {"L": PART_RGB["arm.L"], "R": PART_RGB["arm.R"]}
#: A character mesh's colour when its object colour is left at Blender's default (white).
CHARACTER_RGB = (0.45, 0.32, 0.22)
PALE_FRACTION = 0.18   # colour share of the oldest pose (1.0 = full colour)
DEPTH_STEP_M = 0.35    # each newer pose sits this much nearer the camera (-Y)
RESOLUTION_X = 1280
MARGIN_M = 0.25


def sample_frames(frame_start: int, frame_end: int, fps: float, samples: Optional[int] = None,
                  event_frames: Sequence[int] = ()) -> List[int]:
    """Frames to draw: evenly spaced over the clip (about one per 0.4 s, 6..12 of them), plus the
    event frames (grasps), without duplicates, sorted."""
    span = frame_end - frame_start
    if samples is None:
        samples = int(np.clip(round(span / fps / 0.4) + 1, 6, 12))
    frames = {int(round(f)) for f in np.linspace(frame_start, frame_end, samples)}
    frames.update(int(f) for f in event_frames if frame_start <= f <= frame_end)
    return sorted(frames)


def _event_frames(traj, frame_start: int, fps: float) -> List[int]:
    """The frames the preview always draws: every grasp, and for each flight its release and
    the middle of its time in the air (where the COM parabola is near its apex)."""
    times = [e.time_s for e in traj.events if e.type == "grasp"]
    t_end = float(traj.time_s[-1])
    for f in traj.flights or ():
        times += [f.release_time_s, 0.5 * (f.release_time_s + f.end_time_s(t_end))]
    return [int(round(frame_start + t * fps)) for t in times]  # (event times: from frame_start)


def _mix(rgb, amount: float) -> Tuple[float, float, float, float]:
    r = [BACKGROUND_RGB[i] + (rgb[i] - BACKGROUND_RGB[i]) * amount for i in range(3)]
    return (r[0], r[1], r[2], 1.0)


def _rig_parts(rig) -> List["bpy.types.Object"]:
    return [o for o in rig.children_recursive if o.type == 'MESH']


def _path_object(name: str, points_xz: np.ndarray, y_m: float, radius_m: float, rgb,
                 collection, radius: Optional[np.ndarray] = None) -> "bpy.types.Object":
    curve = bpy.data.curves.new(name, type='CURVE')
    curve.dimensions = '3D'
    curve.bevel_depth = radius_m
    curve.bevel_resolution = 2
    spline = curve.splines.new('POLY')
    spline.points.add(len(points_xz) - 1)
    co = np.zeros((len(points_xz), 4), dtype=np.float32)
    co[:, 0] = points_xz[:, 0]
    co[:, 1] = y_m
    co[:, 2] = points_xz[:, 1]
    co[:, 3] = 1.0
    spline.points.foreach_set("co", co.ravel())
    if radius is not None:  # per point, x radius_m
        spline.points.foreach_set("radius", np.asarray(radius, dtype=np.float32))
    obj = bpy.data.objects.new(name, curve)
    obj.color = (*rgb, 1.0)
    collection.objects.link(obj)
    return obj


def _disc_object(name: str, x_m: float, z_m: float, y_m: float, radius_m: float, rgb,
                 collection, segments: int = 24) -> "bpy.types.Object":
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    verts = [(radius_m * math.cos(a), 0.0, radius_m * math.sin(a)) for a in angles]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], [list(range(segments))])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = (x_m, y_m, z_m)
    obj.color = (*rgb, 1.0)
    collection.objects.link(obj)
    return obj


def _label_object(name: str, text: str, x_m: float, z_m: float, y_m: float, size_m: float, rgb,
                  collection) -> "bpy.types.Object":
    curve = bpy.data.curves.new(name, type='FONT')
    curve.body = text
    curve.size = size_m
    curve.align_x = 'CENTER'
    obj = bpy.data.objects.new(name, curve)
    obj.location = (x_m, y_m, z_m)
    obj.rotation_euler = (math.pi / 2.0, 0.0, 0.0)  # text plane -> x-z plane, facing -Y
    obj.color = (*rgb, 1.0)
    collection.objects.link(obj)
    return obj


def _bounds_xz(traj, holders_xz: np.ndarray, extra_xz: Sequence[np.ndarray] = ()
               ) -> Tuple[float, float, float, float]:
    q = np.asarray(traj.qpos, dtype=float)
    pts = [q[:, :2], kin.hip_pos(q, traj.params),
           kin.palm_pos(q, traj.params, "L"), kin.palm_pos(q, traj.params, "R"), holders_xz,
           *extra_xz]
    allp = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in pts])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo = allp.min(axis=0) - MARGIN_M
    hi = allp.max(axis=0) + MARGIN_M
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


class _RenderSettings:
    """The scene's render settings the preview changes, saved on entry and put back on exit:
    engine, output path and format, resolution, camera, world, colour management, Workbench
    shading, and the post-processing the .blend may have set up (compositor, sequencer,
    multiview), which the preview turns off so that the render writes one image, the preview,
    and nothing else (no File Output node, no per-view files)."""

    RENDER = ("engine", "filepath", "resolution_x", "resolution_y", "resolution_percentage",
              "film_transparent", "use_compositing", "use_sequencer", "use_multiview")
    SHADING = ("light", "color_type", "show_shadows", "show_object_outline")

    def __init__(self, scene):
        self.scene = scene
        self.frame = scene.frame_current

    def __enter__(self) -> "_RenderSettings":
        scene, render = self.scene, self.scene.render
        self.render = {name: getattr(render, name) for name in self.RENDER}
        self.file_format = render.image_settings.file_format
        self.shading = {name: getattr(scene.display.shading, name) for name in self.SHADING}
        self.scene_ids = {"camera": scene.camera, "world": scene.world}
        self.view = (scene.view_settings.view_transform, scene.view_settings.look)
        return self

    def __exit__(self, *exc) -> None:
        scene, render = self.scene, self.scene.render
        for name, value in self.render.items():
            setattr(render, name, value)
        render.image_settings.file_format = self.file_format
        for name, value in self.shading.items():
            setattr(scene.display.shading, name, value)
        scene.camera = self.scene_ids["camera"]
        scene.world = self.scene_ids["world"]
        scene.view_settings.view_transform, scene.view_settings.look = self.view


def _part_rgb(part) -> Tuple[float, float, float]:
    if part.get("brachiation_part", "") in PART_RGB:
        return PART_RGB[part["brachiation_part"]]
    rgb = tuple(part.color[:3])
    return CHARACTER_RGB if min(rgb) > 0.99 else rgb


def _add_ghosts(scene, parts, frames: Sequence[int], coll, created: list) -> List[np.ndarray]:
    """Copies of the evaluated meshes (the rig's or a character's) at each sample frame, older
    paler and farther back; returns each copy's (x, z) vertex extremes (world, before the
    depth shift)."""
    extents: List[np.ndarray] = []
    n = len(frames)
    for i, frame in enumerate(frames):
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        age = 1.0 if n == 1 else i / (n - 1)
        amount = PALE_FRACTION + (1.0 - PALE_FRACTION) * age ** 1.5
        for part in parts:
            evaluated = part.evaluated_get(depsgraph)
            mesh = bpy.data.meshes.new_from_object(evaluated)
            created.append((bpy.data.meshes, mesh))
            ghost = bpy.data.objects.new(f"{part.name}@{frame}", mesh)
            created.append((bpy.data.objects, ghost))
            m = evaluated.matrix_world.copy()
            if len(mesh.vertices):
                co = np.empty(3 * len(mesh.vertices))
                mesh.vertices.foreach_get("co", co)
                w = co.reshape(-1, 3) @ np.array(m)[:3, :3].T + np.array(m)[:3, 3]
                extents.append(np.array([w[:, [0, 2]].min(axis=0), w[:, [0, 2]].max(axis=0)]))
            m.translation.y -= DEPTH_STEP_M * (i + 1)
            ghost.matrix_world = m
            ghost.color = _mix(_part_rgb(part), amount)
            coll.objects.link(ghost)
    return extents


def _add_paths_and_holders(traj, mirror: np.ndarray, coll, created: list) -> None:
    """Behind the ghosts: the centre of mass and palm paths, a disc behind each holder (bars
    are seen end-on) and its index above it."""
    q = np.asarray(traj.qpos, dtype=float)
    y_back = 0.5
    com = kin.com_pos(q, traj.params) * mirror
    airborne = np.array([not h for h in traj.holding_hand], dtype=bool)  # flight: drawn thicker
    obj = _path_object("COM path", com, y_back, 0.006, COM_PATH_RGB, coll,
                       np.where(airborne, FLIGHT_PATH_RADIUS, 1.0) if airborne.any() else None)
    created += [(bpy.data.curves, obj.data), (bpy.data.objects, obj)]
    for hand, rgb in PALM_PATH_RGB.items():
        palm = kin.palm_pos(q, traj.params, hand) * mirror
        obj = _path_object(f"palm {hand} path", palm, y_back, 0.004, rgb, coll)
        created += [(bpy.data.curves, obj.data), (bpy.data.objects, obj)]
    for index, (x_m, z_m) in enumerate(np.asarray(traj.holders.positions_m) * mirror):
        x_m, z_m = float(x_m), float(z_m)
        disc = _disc_object(f"holder {index} marker", x_m, z_m, 0.3,
                            max(0.035, 1.8 * traj.holders.radius_m), HOLDER_RGB, coll)
        label = _label_object(f"holder {index} label", str(index), x_m, z_m + 0.07, 0.3,
                              0.09, HOLDER_RGB, coll)
        created += [(bpy.data.meshes, disc.data), (bpy.data.objects, disc),
                    (bpy.data.curves, label.data), (bpy.data.objects, label)]


def _add_camera_and_world(scene, traj, mirror: np.ndarray, coll, created: list,
                          extra_xz: Sequence[np.ndarray] = ()) -> float:
    """An orthographic camera along +Y framing holders, paths and poses (and ``extra_xz``,
    world (x, z) points: a character's poses), and a plain world; returns the image's aspect
    ratio."""
    holders_xz = np.asarray(traj.holders.positions_m, dtype=float)
    x0, x1, z0, z1 = _bounds_xz(traj, holders_xz, [p * mirror for p in extra_xz])
    if mirror[0] < 0:
        x0, x1 = -x1, -x0
    width, height = x1 - x0, z1 - z0
    aspect = float(np.clip(width / height, 1.0, 2.4))
    cam_data = bpy.data.cameras.new("Brachiation Preview Camera")
    created.append((bpy.data.cameras, cam_data))
    cam_data.type = 'ORTHO'
    cam_data.ortho_scale = max(width, height * aspect)
    cam_data.clip_start = 0.1
    cam_data.clip_end = 100.0
    cam = bpy.data.objects.new("Brachiation Preview Camera", cam_data)
    created.append((bpy.data.objects, cam))
    cam.location = ((x0 + x1) / 2.0, -20.0, (z0 + z1) / 2.0)
    cam.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
    coll.objects.link(cam)
    scene.camera = cam
    world = bpy.data.worlds.new("Brachiation Preview World")
    created.append((bpy.data.worlds, world))
    world.color = BACKGROUND_RGB
    scene.world = world
    return aspect


def _render_still(scene, filepath: str, aspect: float) -> None:
    """One Workbench image to ``filepath`` (PNG): object colours, outlines, no shadows, true
    colours; a single view, without the file's compositor or sequencer (nothing else written)."""
    render = scene.render
    render.engine = 'BLENDER_WORKBENCH'
    scene.view_settings.view_transform = 'Standard'  # true colours, white background
    scene.view_settings.look = 'None'
    shading = scene.display.shading
    shading.light = 'STUDIO'
    shading.color_type = 'OBJECT'
    shading.show_shadows = False
    shading.show_object_outline = True
    render.resolution_x = RESOLUTION_X
    render.resolution_y = int(round(RESOLUTION_X / aspect))
    render.resolution_percentage = 100
    render.film_transparent = False
    render.use_compositing = False  # a File Output node would write wherever it points
    render.use_sequencer = False
    render.use_multiview = False  # one image, not one per view (name_L.png, name_R.png)
    render.image_settings.file_format = 'PNG'
    render.filepath = filepath
    try:
        bpy.ops.render.render(write_still=True)
    except RuntimeError as err:
        raise BrachiationError(f"preview render failed: {str(err).strip()}") from None


def _remove_created(created: list, coll) -> None:
    for data, block in reversed(created):
        try:
            data.remove(block)
        except ReferenceError:
            pass
    bpy.data.collections.remove(coll)


def preview_meshes(scene, rig) -> List["bpy.types.Object"]:
    """The meshes the preview draws: those of the characters bound to ``rig`` (in the scene,
    not hidden from render), or, without a character, the rig's capsules."""
    meshes = [m for c in sorted(bound_characters(scene, rig), key=lambda o: o.name)
              for m in character_meshes(c)
              if scene.objects.get(m.name) == m and not m.hide_render]
    return meshes or _rig_parts(rig)


def render_preview(scene, rig, traj, filepath: str, *, frame_start: int, fps: float,
                   samples: Optional[int] = None) -> List[int]:
    """Render the onion-skin preview of ``rig``'s baked motion to ``filepath`` (PNG).

    ``traj`` is the baked trajectory (for the paths and the framing).  Returns the frames drawn.
    With characters bound to ``rig`` their meshes are drawn instead of the rig's capsules
    (:func:`preview_meshes`).  Raises BrachiationError when the rig has no meshes or Workbench
    cannot render.  The scene is as before afterwards (render settings, hidden parts, frame;
    the temporary objects gone).
    """
    # the trajectory is in the physics frame; the scene's x is facing * physics x
    mirror = np.array([facing(rig), 1.0])
    parts = _rig_parts(rig)
    if not parts:
        raise BrachiationError(f"rig '{rig.name}' has no mesh parts to draw in the preview")
    frame_end = int(round(frame_start + (traj.time_s[-1] - traj.time_s[0]) * fps))
    frames = sample_frames(frame_start, frame_end, fps, samples, _event_frames(traj, frame_start, fps))
    drawn = preview_meshes(scene, rig)
    hide = parts + [o for o in drawn if o not in parts]
    hidden = {o.name: o.hide_render for o in hide}
    created: list = []  # (collection of bpy.data, datablock)
    coll = bpy.data.collections.new(PREVIEW_COLLECTION)
    scene.collection.children.link(coll)
    saved = _RenderSettings(scene)
    try:
        with saved:
            extents = _add_ghosts(scene, drawn, frames, coll, created)
            for part in hide:
                part.hide_render = True
            _add_paths_and_holders(traj, mirror, coll, created)
            aspect = _add_camera_and_world(scene, traj, mirror, coll, created,
                                           extents if drawn != parts else ())
            _render_still(scene, filepath, aspect)
        return frames
    finally:
        for name, value in hidden.items():
            obj = bpy.data.objects.get(name)
            if obj is not None:
                obj.hide_render = value
        _remove_created(created, coll)
        scene.frame_set(saved.frame)
