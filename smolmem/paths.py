"""Locates the data folders (MJCF models, configs) that ship with the package."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parent.parent


def data_dir(name: str) -> Path:
    """Return the installed data folder `name` (e.g. "sim").

    A wheel carries the folder inside the package as `smolmem/_data/<name>`; an editable
    checkout reads it from the repository's top level.
    """
    packaged = Path(str(resources.files("smolmem"))) / "_data" / name
    if packaged.is_dir():
        return packaged
    checkout = _REPO_ROOT / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"smolmem data folder '{name}' is missing; reinstall smolmem (pip install smolmem).")


def cache_dir() -> Path:
    """smolmem's cache of derived files (converted tokenizers, captions): $SMOLMEM_CACHE or ~/.cache/smolmem."""
    return Path(os.environ.get("SMOLMEM_CACHE", Path.home() / ".cache" / "smolmem"))
