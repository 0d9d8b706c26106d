"""hoi.view_picture: a PNG loaded into bpy.data.images (reused, reloaded when the file changed) and
shown in an Image Editor (hoi_addon.pictures).

The bpy module has no window: the operator only loads there; where the picture goes when there
are windows is tested on stand-in window managers (show_picture's choice of area).
"""

import os
import types

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.blender


def _png(path, width, height, value):
    from PIL import Image

    pixels = np.full((height, width, 3), value, dtype=np.uint8)
    Image.fromarray(pixels).save(path)
    return path


def _images_from(path):
    target = os.path.normpath(str(path))
    return [i for i in bpy.data.images if i.filepath and os.path.normpath(bpy.path.abspath(i.filepath)) == target]


def test_load_reuse_and_reload(fresh_file, tmp_path):
    path = _png(tmp_path / "curve.png", 4, 3, 200)
    assert bpy.ops.hoi.view_picture(filepath=str(path)) == {'FINISHED'}
    [image] = _images_from(path)
    assert tuple(image.size) == (4, 3)
    assert abs(image.pixels[0] - 200 / 255) < 0.01
    count = len(bpy.data.images)

    assert bpy.ops.hoi.view_picture(filepath=str(path)) == {'FINISHED'}
    assert len(bpy.data.images) == count and _images_from(path) == [image]     # reused

    stat = os.stat(path)
    _png(path, 8, 5, 10)                       # the file changed on disk
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    assert bpy.ops.hoi.view_picture(filepath=str(path)) == {'FINISHED'}
    assert len(bpy.data.images) == count and _images_from(path) == [image]
    assert tuple(image.size) == (8, 5)         # reloaded
    assert abs(image.pixels[0] - 10 / 255) < 0.01


def test_relative_to_the_blend(fresh_file, tmp_path):
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    path = _png(tmp_path / "shot_metrics.png", 2, 2, 90)
    assert bpy.ops.hoi.view_picture(filepath="//shot_metrics.png") == {'FINISHED'}
    assert len(_images_from(path)) == 1


@pytest.mark.parametrize("name, content, message", [
    ("missing.png", None, "the picture does not exist"),
    ("notes.txt", b"hello", "not a PNG picture"),
    ("broken.png", b"\x89PNG\r\n\x1a\n not really", "cannot read it as an image"),
])
def test_bad_pictures_are_refused(fresh_file, tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    before = sorted(i.name for i in bpy.data.images)
    with pytest.raises(RuntimeError, match=message) as error:
        bpy.ops.hoi.view_picture(filepath=str(path))
    assert str(path) in str(error.value)
    assert sorted(i.name for i in bpy.data.images) == before


def test_no_picture_given(fresh_file):
    with pytest.raises(RuntimeError, match="no picture given"):
        bpy.ops.hoi.view_picture(filepath="")


# -- where it is shown ------------------------------------------------------------------------------
class _Area:
    def __init__(self, kind, width=100, height=100):
        self.type, self.width, self.height = kind, width, height
        self.spaces = types.SimpleNamespace(active=types.SimpleNamespace(image=None))
        self.redrawn = 0

    def tag_redraw(self):
        self.redrawn += 1


def _window(*areas):
    return types.SimpleNamespace(screen=types.SimpleNamespace(areas=list(areas)))


def _context(windows, current=None):
    return types.SimpleNamespace(window_manager=types.SimpleNamespace(windows=windows), window=current)


def test_an_open_image_editor_is_used(addon):
    from hoi_animator.hoi_addon.pictures import EXISTING_EDITOR, show_picture

    view, editor, other = _Area('VIEW_3D'), _Area('IMAGE_EDITOR'), _Area('IMAGE_EDITOR')
    main, second = _window(view, editor), _window(other)
    image = object()
    opened = []
    assert show_picture(_context([second, main], current=main), image, opened.append,
                        background=False) == EXISTING_EDITOR
    assert editor.spaces.active.image is image and editor.redrawn == 1      # the current window's first
    assert other.spaces.active.image is None and view.type == 'VIEW_3D' and not opened


def test_without_an_image_editor_a_new_window_opens(addon):
    from hoi_animator.hoi_addon.pictures import NEW_WINDOW, show_picture

    view, outliner = _Area('VIEW_3D', 800, 600), _Area('OUTLINER', 200, 600)
    main = _window(view, outliner)
    fresh = _Area('VIEW_3D', 640, 480)
    new = _window(fresh)
    windows = [main]

    def open_window(context):
        windows.append(new)
        return new

    image = object()
    assert show_picture(_context(windows, current=main), image, open_window, background=False) == NEW_WINDOW
    assert fresh.type == 'IMAGE_EDITOR' and fresh.spaces.active.image is image
    assert (view.type, outliner.type) == ('VIEW_3D', 'OUTLINER')             # the artist's areas stay
    assert view.spaces.active.image is None


def test_in_the_background_it_only_loads(addon):
    from hoi_animator.hoi_addon.pictures import LOADED, show_picture

    editor = _Area('IMAGE_EDITOR')
    assert show_picture(_context([_window(editor)]), object(), background=True) == LOADED
    assert editor.spaces.active.image is None
    assert show_picture(_context([]), object(), background=False) == LOADED
