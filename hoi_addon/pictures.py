"""Pictures where people look (issue #7): a PNG the add-on wrote, loaded into ``bpy.data.images``
and shown in an Image Editor (``hoi.view_picture``).

Loading reuses the Image already loaded from the same file and reloads it when the file changed
on disk (its modification time is kept on the Image as ``hoi_picture_stamp``).

Showing changes none of the artist's editors: the picture goes into an Image Editor that is
already open (the current window's first, else another window's); only when there is none does
it open a NEW window (``wm.window_new``; every window has its own screen) and make that new
window's largest area an Image Editor. In ``blender --background`` (no window) the picture is only loaded.
"""

from __future__ import annotations

import os

import bpy

from ..core.errors import FileFormatError, InvalidInputError

PROP_STAMP = "hoi_picture_stamp"

#: where a picture went (show_picture's outcome)
LOADED, EXISTING_EDITOR, NEW_WINDOW = "loaded", "existing Image Editor", "new window"


def _normalized(path: str) -> str:
    return os.path.normcase(os.path.normpath(os.path.abspath(bpy.path.abspath(str(path)))))


def _stamp(path: str) -> str:
    stat = os.stat(path)
    # a string: IDProperty integers are 32-bit, nanoseconds are not
    return f"{stat.st_mtime_ns}:{stat.st_size}"


def find_loaded(path: str):
    """The Image of ``bpy.data.images`` loaded from the file ``path``, or None."""
    target = _normalized(path)
    for image in bpy.data.images:
        if image.source == 'FILE' and image.filepath and image.library is None:
            if _normalized(image.filepath) == target:
                return image
    return None


def load_picture(path: str):
    """(Image, how) of the PNG ``path``: how is "loaded", "reused" or "reloaded".

    Raises InvalidInputError for a path that is not a .png file that exists and FileFormatError
    for a file Blender cannot read as an image (nothing is added then).
    """
    if not isinstance(path, str) or not path.strip():
        raise InvalidInputError("no picture given: pass the filepath of a PNG")
    absolute = os.path.normpath(os.path.abspath(bpy.path.abspath(path)))
    if not absolute.lower().endswith(".png"):
        raise InvalidInputError(f"{absolute}: not a PNG picture (.png)")
    if not os.path.isfile(absolute):
        raise InvalidInputError(f"{absolute}: the picture does not exist (write it again, e.g. with hoi report, "
                                "or pick another one)")
    stamp = _stamp(absolute)
    image = find_loaded(absolute)
    if image is not None:
        if image.get(PROP_STAMP) == stamp and image.has_data:
            return image, "reused"
        image.reload()
        image[PROP_STAMP] = stamp
        return image, "reloaded"
    try:
        image = bpy.data.images.load(absolute, check_existing=False)
    except RuntimeError as exc:
        raise FileFormatError(f"{absolute}: Blender cannot read it as an image ({exc})") from None
    if image.size[0] == 0 or image.size[1] == 0:
        bpy.data.images.remove(image)
        raise FileFormatError(f"{absolute}: Blender cannot read it as an image (no pixels)")
    image[PROP_STAMP] = stamp
    return image, "loaded"


def image_editors(window_manager, first_window=None) -> list:
    """[(window, area)] of the open Image Editors, ``first_window``'s first."""
    windows = list(getattr(window_manager, "windows", None) or ())
    if first_window is not None and first_window in windows:
        windows.remove(first_window)
        windows.insert(0, first_window)
    found = []
    for window in windows:
        screen = getattr(window, "screen", None)
        for area in (getattr(screen, "areas", None) or ()):
            if area.type == 'IMAGE_EDITOR':
                found.append((window, area))
    return found


def _open_window(context):
    """The new window ``wm.window_new`` opened (None if it opened none)."""
    wm = context.window_manager
    before = {w.as_pointer() for w in wm.windows}
    window = context.window or wm.windows[0]
    with context.temp_override(window=window, screen=window.screen):
        bpy.ops.wm.window_new()
    return next((w for w in wm.windows if w.as_pointer() not in before), None)


def show_picture(context, image, open_window=_open_window, background=None) -> str:
    """Show ``image`` in an Image Editor; return LOADED (no window), EXISTING_EDITOR or NEW_WINDOW.

    open_window(context) -> the new window; background: default ``bpy.app.background`` (a test
    passes stand-ins for both)."""
    wm = getattr(context, "window_manager", None)
    background = bpy.app.background if background is None else background
    if background or wm is None or not list(getattr(wm, "windows", None) or ()):
        return LOADED
    editors = image_editors(wm, getattr(context, "window", None))
    if editors:
        _window, area = editors[0]
        how = EXISTING_EDITOR
    else:
        window = open_window(context)
        areas = list(getattr(getattr(window, "screen", None), "areas", None) or ())
        if not areas:
            return LOADED
        # the new window's own (largest) area: none of the artist's editors changes
        area = max(areas, key=lambda a: a.width * a.height)
        area.type = 'IMAGE_EDITOR'
        how = NEW_WINDOW
    space = area.spaces.active
    space.image = image
    area.tag_redraw()
    return how


__all__ = ["load_picture", "show_picture", "find_loaded", "image_editors", "LOADED", "EXISTING_EDITOR",
           "NEW_WINDOW", "PROP_STAMP"]
