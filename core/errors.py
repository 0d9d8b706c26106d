"""The project's one exception tree.

Every error a user can cause derives from :class:`HoiError`; its message names
what is concerned (file, topic, frame, object, parameter) and what to do.
Callers at the edges (the ``hoi`` command line, Blender operators) catch
``HoiError`` and show its message without a traceback.
"""


class HoiError(Exception):
    """Base of every error raised on purpose by HOI Animator."""


class InvalidInputError(HoiError, ValueError):
    """A value, array or file content the user gave is not acceptable."""


class AnatomyError(InvalidInputError):
    """A hand anatomy (rest keypoints, thickness) is malformed or degenerate."""


class FileFormatError(HoiError):
    """A file cannot be read: wrong format, wrong version, corrupt content."""


class SceneError(HoiError):
    """The Blender scene does not hold what an operation needs (no hand, ...)."""


class ExportError(HoiError):
    """Writing an output file failed (path not writable, exporter error)."""


class RecordingError(FileFormatError):
    """A recording cannot be read or written: corrupt record, missing channel, bad image.

    path, topic, frame : what the message names (topic and frame may be None)
    """

    def __init__(self, message: str, path=None, topic=None, frame=None):
        super().__init__(message)
        self.path, self.topic, self.frame = path, topic, frame


class RecordingWarning(UserWarning):
    """Something in a recording is off but its complete frames are usable (e.g. truncation)."""


class RigBonesError(SceneError):
    """The hand's bones cannot be found on another rig's armature (FBX import, retargeting)."""


class HandNotFoundError(RigBonesError):
    """No recognisable hand on an armature: the message lists the bones found and how to map them."""


class MissingBonesError(RigBonesError):
    """A bone mapping names bones that the armature does not have (the message names them)."""


class AmbiguousHandError(RigBonesError):
    """An armature (or FBX) holds both hands and no side was chosen (the message names the option)."""


class MappingFileError(FileFormatError):
    """A bone mapping JSON file is unreadable or malformed (the message names the file)."""
