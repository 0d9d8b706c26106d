"""Helpers shared by the ``hoi`` subcommand modules (``core/cli_*.py``)."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import FileFormatError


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
    """Write atomically (core.files.write_atomic: a temporary file beside the target, then rename)."""
    from .files import write_atomic

    write_atomic(path, lambda fh: fh.write(text), mode="w")


