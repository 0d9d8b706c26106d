"""Helpers shared by the ``hoi`` subcommand modules (``core/cli_*.py``)."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import ExportError, FileFormatError


def read_json(path: str) -> object:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{path}: not valid JSON ({exc})") from None


def write_text_atomically(path: str, text: str) -> None:
    """Write atomically: a temporary file beside the target, then rename."""
    target = Path(path)
    if not target.parent.is_dir():
        raise ExportError(f"{path}: the folder {target.parent} does not exist; create it or choose another path")
    temporary = target.with_name(f".{target.name}.tmp")
    try:
        temporary.write_text(text)
        temporary.replace(target)
    except OSError as exc:
        temporary.unlink(missing_ok=True)
        raise ExportError(f"{path}: cannot be written ({exc.strerror})") from None


