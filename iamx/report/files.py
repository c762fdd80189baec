"""Atomic file output for report artifacts: a reader never sees a half-written table or PNG."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def write_atomic(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Call `write(temp)` on a temp file beside `path`, then rename it over `path`.

    The temp file lives in the same directory (so the rename is atomic: one filesystem) and is
    removed if `write` fails. Parent directories are created.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temp = target.with_name(f".{target.name}.tmp")
    try:
        write(temp)
        os.replace(temp, target)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    return target


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write `text` as UTF-8 to `path` atomically (see `write_atomic`)."""
    return write_atomic(path, lambda temp: temp.write_text(text, encoding="utf-8", newline="\n"))
