"""Writing files atomically: a temporary file in the target's folder, then a rename; and a
file's content digest.

Learned data (priors, object models, grasps) is written this way (design.md, issue #7's safety
rules), so an interrupted write never leaves a half file under the user's name and an existing
file is replaced only by a complete one.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from .errors import ExportError


def write_atomic(path, write, mode: str = "wb") -> Path:
    """Write ``path`` through ``write(file)`` into a temporary file beside it, then rename.

    mode : "wb" (binary) or "w" (UTF-8 text). The file gets the user's usual permissions
    (mkstemp's 0600 widened by the umask). Raises ExportError when the folder does not exist or
    the file cannot be written; the temporary file is removed on any failure.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise ExportError(f"{path}: the folder {folder} does not exist; create it or choose another path")
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as fh:
            write(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
        tmp = None
    except OSError as exc:
        raise ExportError(f"{path}: cannot be written ({exc.strerror or exc})") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return target


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes, as hex (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def open_versioned_npz(path, file_format: str, version: int, missing: str, not_ours: str, remedy: str):
    """Open a versioned ``.npz`` of the project (a prior, an object model) and check its kind.

    Returns (numpy NpzFile, set of its array names); the caller closes it (``with data:``).
    Raises FileFormatError "{path}: {missing}" when there is no such file, "{path}: {not_ours}"
    when it is not an npz, and "{path}: format F version V, expected ...; {remedy}" for another
    format or version.
    """
    import numpy as np

    from .errors import FileFormatError

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: {missing}")
    try:
        data = np.load(path, allow_pickle=False)
        files = set(data.files)
    except Exception:  # noqa: BLE001 - numpy raises many kinds for a non-npz file
        raise FileFormatError(f"{path}: {not_ours}") from None
    found = str(data["format"]) if "format" in files else None
    found_version = int(data["format_version"]) if "format_version" in files else None
    if found != file_format or found_version != version:
        data.close()
        raise FileFormatError(f"{path}: format {found!r} version {found_version!r}, expected {file_format!r} "
                              f"version {version}; {remedy}")
    return data, files
