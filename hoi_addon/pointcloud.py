"""The streamed depth point cloud of an imported recording.

A point cloud object is a mesh of loose vertices (one per valid depth pixel,
in the OpenCV camera frame, the object carrying the camera frame's world
transform) with a ``hoi_color`` color attribute and a geometry-nodes
modifier that turns the vertices into render points. The object's custom
properties say where its data comes from:

* ``hoi_recording``: the recording's path (absolute or ``//`` relative to the
  .blend), so the handler works after the .blend is saved and reopened;
* ``hoi_recording_frame_start``: the scene frame showing the recording's
  frame 0;
* ``hoi_point_stride``: every n-th pixel in x and y (1 = all).

A ``frame_change_post`` handler (persistent across file loads) refills every
such object with the ONE frame the scene is on: the recording is opened
lazily once per path and kept open (a streaming reader: only that frame is
decoded), and closed when a file is loaded or the add-on unregisters. A
missing or unreadable recording empties the cloud and prints one line per
path, never an exception in the handler.
"""

from __future__ import annotations

import contextlib
import os

import bpy
import numpy as np

from ..core.errors import HoiError
from .registration import add_handlers, remove_handlers

PROP_RECORDING = "hoi_recording"
PROP_FRAME_START = "hoi_recording_frame_start"
PROP_POINT_STRIDE = "hoi_point_stride"
COLOR_ATTRIBUTE = "hoi_color"
NO_COLOR = (0.7, 0.7, 0.7)

#: {absolute path: (ExitStack, Recording, (mtime, size))} recordings opened by the handler
_open: dict = {}
#: paths whose failure was already printed (cleared when a file loads)
_reported: set = set()
_suspended = 0


def resolve_path(path: str) -> str:
    """The absolute path of a stored ``hoi_recording`` value (``//`` relative to the .blend)."""
    return os.path.normpath(os.path.abspath(bpy.path.abspath(str(path))))


def recording_for(path: str):
    """The open Recording for ``path`` (opened on first use and kept open)."""
    key = resolve_path(path)
    try:
        stat = os.stat(key)
        signature = (stat.st_mtime_ns, stat.st_size)
    except OSError:
        signature = None
    entry = _open.get(key)
    if entry is not None:
        if entry[2] == signature:
            return entry[1]
        _open.pop(key)  # the file changed on disk: read it afresh
        entry[0].close()
    from ..core.recording import open_recording  # mcap loads only when a cloud is shown

    stack = contextlib.ExitStack()
    try:
        recording = stack.enter_context(open_recording(key))
    except BaseException:
        stack.close()
        raise
    _open[key] = (stack, recording, signature)
    return recording


def close_all() -> None:
    """Close every recording the handler opened."""
    while _open:
        _key, (stack, _recording, _signature) = _open.popitem()
        try:
            stack.close()
        except Exception:  # closing a broken file must not break unregistering
            pass


def is_point_cloud(obj) -> bool:
    return obj is not None and obj.type == 'MESH' and isinstance(obj.get(PROP_RECORDING), str)


def frame_points(recording, index: int, stride: int = 1):
    """(points (N, 3) OpenCV camera frame, colors (N, 3) 0..1) of frame ``index``'s valid depth pixels.

    Pixels in row-major order, every ``stride``-th in x and y; colors are the
    registered color image's sRGB values, grey without a color image.
    """
    frame = recording.frame(index)
    xyz = np.asarray(recording.calibration.backproject(frame.depth), dtype=np.float64)
    color = frame.color
    if stride > 1:
        xyz = xyz[::stride, ::stride]
        color = color[::stride, ::stride] if color is not None else None
    valid = np.all(np.isfinite(xyz), axis=-1)
    points = xyz[valid]
    if color is not None:
        colors = np.asarray(color, dtype=np.float32)[valid] / 255.0
    else:
        colors = np.tile(np.asarray(NO_COLOR, dtype=np.float32), (len(points), 1))
    return points, colors


def set_points(mesh, points: np.ndarray, colors: np.ndarray) -> None:
    """Replace ``mesh``'s geometry by loose vertices with a ``hoi_color`` point attribute."""
    mesh.clear_geometry()
    n = len(points)
    if n:
        mesh.vertices.add(n)
        mesh.vertices.foreach_set("co", np.asarray(points, dtype=np.float32).ravel())
    attribute = mesh.color_attributes.get(COLOR_ATTRIBUTE)
    if attribute is None:
        attribute = mesh.color_attributes.new(COLOR_ATTRIBUTE, 'BYTE_COLOR', 'POINT')
    if n:
        rgba = np.ones((n, 4), dtype=np.float32)
        rgba[:, :3] = colors
        attribute.data.foreach_set("color_srgb", rgba.ravel())
    mesh.color_attributes.active_color = attribute
    mesh.update()


def update_point_cloud(obj, scene_frame: int, strict: bool = False) -> int:
    """Show the recording frame of ``scene_frame`` in the point cloud ``obj``; return the point count.

    Frames outside the recording show no points. strict : raise HoiError
    (and OSError) instead of emptying the cloud and printing.
    """
    path = obj.get(PROP_RECORDING)
    start = int(obj.get(PROP_FRAME_START, 1))
    stride = max(1, int(obj.get(PROP_POINT_STRIDE, 1)))
    try:
        recording = recording_for(path)
        index = int(scene_frame) - start
        if 0 <= index < recording.frame_count:
            points, colors = frame_points(recording, index, stride)
        else:
            points, colors = np.zeros((0, 3)), np.zeros((0, 3))
    except (HoiError, OSError) as exc:
        if strict:
            raise
        key = resolve_path(path) if isinstance(path, str) else str(path)
        if key not in _reported:
            _reported.add(key)
            print(f"HOI: point cloud {obj.name!r}: {exc}", flush=True)
        points, colors = np.zeros((0, 3)), np.zeros((0, 3))
    set_points(obj.data, points, colors)
    return len(points)


@contextlib.contextmanager
def suspended():
    """Within it, frame changes do not refill point clouds (e.g. while an import is undone)."""
    global _suspended
    _suspended += 1
    try:
        yield
    finally:
        _suspended -= 1


@bpy.app.handlers.persistent
def on_frame_change(scene, depsgraph=None):
    if _suspended:
        return
    frame = scene.frame_current
    for obj in scene.objects:
        if is_point_cloud(obj):
            try:
                update_point_cloud(obj, frame)
            except Exception as exc:  # never let a handler raise into Blender's frame change
                print(f"HOI: point cloud {obj.name!r}: {type(exc).__name__}: {exc}", flush=True)


@bpy.app.handlers.persistent
def on_load_pre(*_args):
    close_all()
    _reported.clear()


def _handlers():
    return ((bpy.app.handlers.frame_change_post, on_frame_change), (bpy.app.handlers.load_pre, on_load_pre))


def register():
    add_handlers(_handlers())


def unregister():
    remove_handlers(_handlers())
    close_all()
    _reported.clear()


__all__ = ["update_point_cloud", "frame_points", "set_points", "recording_for", "close_all",
           "is_point_cloud", "resolve_path", "suspended", "on_frame_change",
           "PROP_RECORDING", "PROP_FRAME_START", "PROP_POINT_STRIDE", "COLOR_ATTRIBUTE"]
