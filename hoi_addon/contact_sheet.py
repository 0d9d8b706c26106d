"""A contact sheet of a shot: a few frames rendered small and tiled into one PNG, headless.

:func:`render_contact_sheet` renders ``frames`` of a scene (by default
:data:`DEFAULT_TILES` frames evenly spaced over the scene's frame range) at
``tile`` pixels each with Cycles on the CPU (:data:`CYCLES_SAMPLES` samples,
OpenImageDenoise when the build has it) or Workbench, and tiles them
``columns`` wide into one PNG with the frame number drawn on every tile.

What it renders through:

* the scene's camera when it has one (``camera=None``; the tiles then take the scene's render
  aspect ratio, their width kept); otherwise, or with
  ``camera="frame"``, a temporary camera that frames the subjects over ALL the
  chosen frames: the world bounding boxes of the evaluated meshes of the HOI
  hands and of the objects with ``hoi_model`` (shared/spec/scene.md), seen
  from :data:`VIEW_DIRECTION` with a margin of :data:`MARGIN`;
* for Cycles, when the scene has no visible light, a temporary key and fill
  sun light, and a temporary grey world when the scene has none. Workbench
  lights by itself. Transparent pixels (no world) are laid over
  :data:`BACKGROUND`.

The scene is left exactly as it was: every datablock added (camera, lights,
world, the "Render Result" image) is removed and the render settings, the
scene's camera, world, current frame and subframe are restored, in a
``finally`` block, so also after an error. The tiles are rendered into a
temporary folder; the sheet is written to a temporary file beside ``path`` and
renamed over it (``core.files.write_atomic``).

Measured on this project's 2-core CPU machine (bpy 5.0.1 module, 320x240):
Workbench about 0.2 s a frame (plus about 1.4 s once for software EGL),
Cycles at 16 samples with denoising about 1 s a frame.
"""

from __future__ import annotations

import math
import os
import tempfile
import time

import bpy
import numpy as np

from ..core.errors import InvalidInputError, SceneError
from ..core.files import write_atomic
from .rig import find_hands
from .scene_input import find_objects

DEFAULT_TILES = 8
TILE = (320, 240)
COLUMNS = 4
CYCLES_SAMPLES = 16
#: "cycles" / "workbench" (the command line's names) -> Blender's engine ids
ENGINES = {"cycles": "CYCLES", "workbench": "BLENDER_WORKBENCH"}
#: from the subjects' centre towards the temporary camera (world axes): front right, a little above
VIEW_DIRECTION = (0.9, -1.2, 0.8)
#: the subjects fill at most 1 / MARGIN of the tile's width and height
MARGIN = 1.15
LENS_MM = 50.0
BACKGROUND = (46, 50, 56)
LABEL_COLOUR = (255, 255, 255)

_RENDER_SETTINGS = ("engine", "resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x",
                    "pixel_aspect_y", "filepath", "use_file_extension", "use_border", "use_crop_to_border",
                    "use_compositing", "use_sequencer", "film_transparent", "use_multiview", "use_stamp")
_IMAGE_SETTINGS = ("file_format", "color_mode", "color_depth", "compression")
_CYCLES_SETTINGS = ("device", "samples", "use_denoising", "denoiser")


# -- choosing frames and subjects ---------------------------------------------------------------------------------
def pick_frames(frame_start: int, frame_end: int, count: int = DEFAULT_TILES) -> list[int]:
    """``count`` whole frames evenly spaced over ``frame_start..frame_end`` (both included, no repeats)."""
    frame_start, frame_end = int(frame_start), int(frame_end)
    if frame_end < frame_start:
        raise SceneError(f"frame range {frame_start}-{frame_end} is empty")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise InvalidInputError(f"the contact sheet needs a whole number of tiles >= 1, not {count!r}")
    count = min(int(count), frame_end - frame_start + 1)
    frames = np.round(np.linspace(frame_start, frame_end, count)).astype(int)
    return sorted({int(f) for f in frames})


def _frames_of(scene, frames) -> list[int]:
    if frames is None:
        return pick_frames(scene.frame_start, scene.frame_end, DEFAULT_TILES)
    if isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
        return pick_frames(scene.frame_start, scene.frame_end, int(frames))
    try:
        chosen = [int(f) for f in frames]
    except (TypeError, ValueError):
        raise InvalidInputError(f"contact sheet frames must be a number of tiles or a list of whole frames, "
                                f"not {frames!r}") from None
    if not chosen:
        raise InvalidInputError("the contact sheet needs at least one frame")
    return chosen


def subjects(scene) -> list:
    """The mesh objects to frame: the HOI hands' skinned meshes and the objects with ``hoi_model`` (or the
    meshes they parent); without either, every mesh of the scene. Objects hidden from render are left out."""
    chosen = []

    def add(obj):
        if obj.type == "MESH" and not obj.hide_render and obj not in chosen:
            chosen.append(obj)

    hands = find_hands(scene)
    for obj in scene.objects:
        if obj.type == "MESH" and any(m.type == "ARMATURE" and m.object in hands for m in obj.modifiers):
            add(obj)
    for obj in find_objects(scene):
        add(obj)
        for child in obj.children_recursive:
            add(child)
    if not chosen:
        for obj in scene.objects:
            add(obj)
    return chosen


def _depsgraph(scene):
    if bpy.context.scene == scene:
        return bpy.context.evaluated_depsgraph_get()
    return scene.view_layers[0].depsgraph


def subject_corners(scene, objects, frames) -> np.ndarray:
    """(8 * len(objects) * len(frames), 3) world corners of the evaluated meshes' bounding boxes, metres.

    Changes the scene's current frame (the caller restores it)."""
    corners = []
    for frame in frames:
        scene.frame_set(int(frame))
        graph = _depsgraph(scene)
        for obj in objects:
            evaluated = obj.evaluated_get(graph)
            box = np.array([tuple(c) for c in evaluated.bound_box], dtype=float)
            matrix = np.array(evaluated.matrix_world, dtype=float)
            corners.append(box @ matrix[:3, :3].T + matrix[:3, 3])
    if not corners:
        raise SceneError(f"scene {scene.name!r} has nothing to frame: no HOI hand mesh, no object with "
                         "'hoi_model' and no mesh visible in renders")
    return np.concatenate(corners)


def frame_points(points: np.ndarray, direction=VIEW_DIRECTION, lens_mm: float = LENS_MM,
                 sensor_mm: float = 36.0, aspect: float = 4 / 3, margin: float = MARGIN):
    """A camera looking along ``-direction`` that sees all ``points`` (N, 3), metres.

    Returns (camera -> world (4, 4) with the camera looking down its -Z and +Y up, distance from the
    points' centre, the points' radius). The field of view is that of a ``lens_mm`` lens on a
    ``sensor_mm`` wide sensor (Blender's AUTO fit: the wider side of the image).
    """
    points = np.asarray(points, dtype=float)
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    back = np.asarray(direction, dtype=float)
    back = back / np.linalg.norm(back)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-6:  # looking straight down
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    half = math.atan(0.5 * sensor_mm / lens_mm)  # half the field of view along the wider side
    tan_x, tan_y = (math.tan(half), math.tan(half) / aspect) if aspect >= 1 else \
        (math.tan(half) * aspect, math.tan(half))
    offset = points - centre
    x, y, z = offset @ right, offset @ up, offset @ back
    radius = float(np.linalg.norm(offset, axis=1).max()) if len(points) else 0.0
    radius = max(radius, 1e-3)
    # a point at depth (distance - z) in front of the camera is inside when |x| <= depth * tan_x (same for y)
    distance = float(np.max(z + margin * np.maximum(np.abs(x) / tan_x, np.abs(y) / tan_y)))
    distance = max(distance, radius * 1.05)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2] = right, up, back
    matrix[:3, 3] = centre + back * distance
    return matrix, distance, radius


# -- the scene state a contact sheet touches ----------------------------------------------------------------------
class _Restorer:
    """Values of (owner, attribute) pairs saved now and set back, in reverse order, by ``restore``."""

    def __init__(self):
        self._saved = []

    def save(self, owner, names):
        for name in names:
            if hasattr(owner, name):
                self._saved.append((owner, name, getattr(owner, name)))

    def set(self, owner, name, value):
        """Save ``owner.name`` (once) and set it; a value the build refuses is skipped."""
        if not any(o == owner and n == name for o, n, _ in self._saved):
            self._saved.append((owner, name, getattr(owner, name)))
        try:
            setattr(owner, name, value)
        except (AttributeError, TypeError, ValueError):
            pass

    def restore(self):
        for owner, name, value in reversed(self._saved):
            try:
                setattr(owner, name, value)
            except (AttributeError, TypeError, ValueError, ReferenceError):
                pass
        self._saved = []


def _add_camera(scene, matrix, distance, radius, created):
    from mathutils import Matrix

    data = bpy.data.cameras.new("HOI Contact Sheet Camera")
    created.append((bpy.data.cameras, data))
    camera = bpy.data.objects.new("HOI Contact Sheet Camera", data)
    created.insert(0, (bpy.data.objects, camera))  # objects before their data
    scene.collection.objects.link(camera)
    data.lens = LENS_MM
    data.sensor_fit = "AUTO"
    data.clip_start = max(1e-4, (distance - radius) * 0.25)
    data.clip_end = distance + 4.0 * radius
    camera.matrix_world = Matrix(matrix.tolist())
    return camera


def _add_lights(scene, created):
    from mathutils import Vector

    for name, energy, towards in (("Key", 4.0, (1.0, -1.0, 1.5)), ("Fill", 1.2, (-1.5, -0.5, 0.5))):
        data = bpy.data.lights.new(f"HOI Contact Sheet {name}", "SUN")
        created.append((bpy.data.lights, data))
        data.energy = energy
        light = bpy.data.objects.new(f"HOI Contact Sheet {name}", data)
        created.insert(0, (bpy.data.objects, light))
        scene.collection.objects.link(light)
        light.rotation_euler = (-Vector(towards)).to_track_quat("-Z", "Y").to_euler()


def _add_world(created):
    world = bpy.data.worlds.new("HOI Contact Sheet World")
    created.append((bpy.data.worlds, world))
    if world.node_tree is None:  # Blender before 5.0 creates worlds without nodes
        world.use_nodes = True
    background = world.node_tree.nodes.get("Background")
    if background is not None:
        background.inputs[0].default_value = (0.18, 0.2, 0.23, 1.0)
    world.color = (0.18, 0.2, 0.23)
    return world


def _has_visible_light(scene) -> bool:
    return any(obj.type == "LIGHT" and not obj.hide_render for obj in scene.objects)


def _setup_engine(scene, engine, tile, samples, restorer):
    render = scene.render
    restorer.save(render, _RENDER_SETTINGS)
    restorer.save(render.image_settings, _IMAGE_SETTINGS)
    restorer.set(render, "engine", engine)
    restorer.set(render, "resolution_x", int(tile[0]))
    restorer.set(render, "resolution_y", int(tile[1]))
    for name, value in (("resolution_percentage", 100), ("pixel_aspect_x", 1.0), ("pixel_aspect_y", 1.0),
                        ("use_file_extension", True), ("use_border", False), ("use_crop_to_border", False),
                        ("use_compositing", False), ("use_sequencer", False), ("film_transparent", False),
                        ("use_multiview", False), ("use_stamp", False)):
        restorer.set(render, name, value)
    restorer.set(render.image_settings, "file_format", "PNG")
    restorer.set(render.image_settings, "color_mode", "RGBA")
    restorer.set(render.image_settings, "color_depth", "8")
    if engine == "CYCLES":
        cycles = scene.cycles
        restorer.save(cycles, _CYCLES_SETTINGS)
        restorer.set(cycles, "device", "CPU")
        restorer.set(cycles, "samples", int(samples))
        denoise = _denoiser_available()
        restorer.set(cycles, "use_denoising", denoise)
        if denoise:
            restorer.set(cycles, "denoiser", "OPENIMAGEDENOISE")
    return _denoiser_available() if engine == "CYCLES" else False


def _denoiser_available() -> bool:
    try:
        import _cycles
    except ImportError:
        return False
    return bool(getattr(_cycles, "with_openimagedenoise", False))


def _engine_id(engine: str) -> str:
    value = str(engine)
    if value.lower() in ENGINES:
        return ENGINES[value.lower()]
    if value in ENGINES.values():
        return value
    raise InvalidInputError(f"unknown render engine {engine!r} for the contact sheet; choose "
                            f"{' or '.join(ENGINES)}")


def _check_tile(tile) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in tile)
    except (TypeError, ValueError):
        raise InvalidInputError(f"the contact sheet tile must be (width, height) in pixels, not {tile!r}") from None
    if width < 16 or height < 16 or width > 4096 or height > 4096:
        raise InvalidInputError(f"the contact sheet tile {width}x{height} must be 16 to 4096 pixels a side")
    return width, height


def _scene_aspect_tile(scene, tile) -> tuple[int, int]:
    """``tile``'s width and the height of the scene's render aspect (so the scene camera frames as it does)."""
    render = scene.render
    width = render.resolution_x * render.pixel_aspect_x
    height = render.resolution_y * render.pixel_aspect_y
    if width <= 0 or height <= 0:
        return tile
    return tile[0], max(16, int(round(tile[0] * height / width)))


# -- tiling -------------------------------------------------------------------------------------------------------
def tile_images(paths, labels, tile, columns, background=BACKGROUND):
    """One PIL image of the PNGs at ``paths`` laid out ``columns`` wide, each labelled (top left)."""
    from PIL import Image, ImageDraw, ImageFont

    width, height = tile
    rows = math.ceil(len(paths) / columns)
    sheet = Image.new("RGB", (columns * width, rows * height), background)
    try:
        font = ImageFont.load_default(size=max(10, height // 16))
    except (TypeError, OSError):  # Pillow without FreeType
        font = ImageFont.load_default()
    for i, (path, label) in enumerate(zip(paths, labels)):
        with Image.open(path) as image:
            image = image.convert("RGBA")
            if image.size != (width, height):
                image = image.resize((width, height))
            tile_image = Image.new("RGBA", image.size, background + (255,))
            tile_image.alpha_composite(image)
        draw = ImageDraw.Draw(tile_image)
        box = draw.textbbox((6, 4), label, font=font)
        draw.rectangle((box[0] - 4, box[1] - 3, box[2] + 4, box[3] + 3), fill=(0, 0, 0, 255))
        draw.text((6, 4), label, fill=LABEL_COLOUR + (255,), font=font)
        sheet.paste(tile_image.convert("RGB"), ((i % columns) * width, (i // columns) * height))
    return sheet


# -- the contact sheet --------------------------------------------------------------------------------------------
def render_contact_sheet(scene, path, frames=None, tile=TILE, engine="CYCLES", columns=COLUMNS,
                         samples: int = CYCLES_SAMPLES, camera=None, progress=None, frames_dir=None) -> dict:
    """Render ``frames`` of ``scene`` and tile them into the PNG ``path``; the scene is left as it was.

    scene : a bpy Scene (rendered with ``bpy.ops.render.render(scene=scene.name)``)
    path : the PNG to write (its folder must exist); replaced atomically
    frames : None (DEFAULT_TILES evenly spaced over the scene's range), a number of tiles, or a list of frames
    tile : (width, height) of one tile in pixels; through the scene's camera the height follows the
        scene's render aspect ratio (the width is kept), so the artist's framing is what the tile shows
    engine : "CYCLES" / "cycles" (CPU, ``samples``, denoised when available) or "BLENDER_WORKBENCH" / "workbench"
    columns : tiles per row (fewer when there are fewer frames)
    camera : None: the scene's camera if it has one, else a temporary camera framing the subjects; "frame":
        always the temporary framing camera
    progress : a callable taking one progress line per rendered frame (default: none)
    frames_dir : an existing folder that keeps every rendered frame as ``frame_NNNN.png`` (N the frame
        number, unlabelled); None: the frames are rendered into a temporary folder and removed

    Returns {"path", "frames", "size" (width, height), "columns", "rows", "engine", "camera" ("scene" or
    "frame"), "seconds"}. Raises InvalidInputError (engine, tile, frames, columns), SceneError (nothing
    to frame), ExportError (the PNG cannot be written).
    """
    from .runner import format_progress

    started = time.monotonic()
    engine = _engine_id(engine)
    tile = _check_tile(tile)
    if isinstance(columns, bool) or not isinstance(columns, (int, np.integer)) or columns < 1:
        raise InvalidInputError(f"the contact sheet needs a whole number of columns >= 1, not {columns!r}")
    if camera not in (None, "scene", "frame"):
        raise InvalidInputError(f"contact sheet camera must be None, 'scene' or 'frame', not {camera!r}")
    target = os.path.abspath(bpy.path.abspath(str(path)))
    folder = os.path.dirname(target)
    if not os.path.isdir(folder):
        from ..core.errors import ExportError

        raise ExportError(f"{target}: the folder {folder} does not exist; create it or choose another path")
    chosen = _frames_of(scene, frames)
    columns = min(int(columns), len(chosen))
    rows = math.ceil(len(chosen) / columns)
    use_scene_camera = camera != "frame" and scene.camera is not None
    if use_scene_camera:
        tile = _scene_aspect_tile(scene, tile)

    images_before = set(bpy.data.images)
    created = []  # (collection, datablock), removed in this order
    restorer = _Restorer()
    restorer.save(scene, ("camera", "world"))
    frame, subframe = scene.frame_current, scene.frame_subframe
    try:
        if not use_scene_camera:
            corners = subject_corners(scene, subjects(scene), chosen)
            matrix, distance, radius = frame_points(corners, aspect=tile[0] / tile[1])
            scene.camera = _add_camera(scene, matrix, distance, radius, created)
        if engine == "CYCLES":
            if not _has_visible_light(scene):
                _add_lights(scene, created)
            if scene.world is None:
                scene.world = _add_world(created)
        denoised = _setup_engine(scene, engine, tile, samples, restorer)
        with tempfile.TemporaryDirectory(prefix="hoi_contact_sheet_") as tiles_folder:
            paths = []
            for i, f in enumerate(chosen):
                scene.frame_set(int(f))
                tile_path = os.path.join(frames_dir or tiles_folder, f"frame_{int(f):04d}.png")
                scene.render.filepath = tile_path
                bpy.ops.render.render(write_still=True, scene=scene.name)
                if not os.path.isfile(tile_path):
                    raise SceneError(f"scene {scene.name!r}: rendering frame {f} wrote no image")
                paths.append(tile_path)
                if progress is not None:
                    progress(format_progress("hoi animate: render", i + 1, len(chosen), f"frame {f}"))
            sheet = tile_images(paths, [f"frame {f}" for f in chosen], tile, columns)
            write_atomic(target, lambda fh: sheet.save(fh, format="PNG"))
    finally:
        restorer.restore()
        if (scene.frame_current, scene.frame_subframe) != (frame, subframe):
            scene.frame_set(frame, subframe=subframe)
        for collection, block in created:
            try:
                collection.remove(block)
            except (ReferenceError, RuntimeError):
                pass
        for image in set(bpy.data.images) - images_before:
            if image.type == "RENDER_RESULT":
                bpy.data.images.remove(image)
    return {
        "path": target,
        "frames": chosen,
        "size": (columns * tile[0], rows * tile[1]),
        "columns": columns,
        "rows": rows,
        "engine": engine,
        "denoised": denoised,
        "camera": "scene" if use_scene_camera else "frame",
        "seconds": time.monotonic() - started,
    }


__all__ = ["render_contact_sheet", "pick_frames", "subjects", "subject_corners", "frame_points", "tile_images",
           "DEFAULT_TILES", "TILE", "COLUMNS", "CYCLES_SAMPLES", "ENGINES"]
