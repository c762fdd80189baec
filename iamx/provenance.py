"""What every run records about where it came from: versions, git revision, command line."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import iamx


def git_revision() -> str | None:
    """The commit of the iamx checkout in use (with "-dirty" if it has local changes), or None
    for an installed package outside a git checkout."""
    root = Path(iamx.__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "iamx"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("-dirty" if dirty else "")


def run_metadata(argv: list[str] | None = None) -> dict[str, Any]:
    import numpy
    import torch

    return {
        "iamx_version": iamx.__version__,
        "git_revision": git_revision(),
        "command_line": list(sys.argv if argv is None else argv),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "host": platform.node(),
    }
