"""Where smolmem's files live and how they are written: the data folders that ship with the package, the cache,
and whole-or-nothing file writes."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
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


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Write to the yielded temporary path; it replaces `path` only when the block finishes without an error,
    so a reader never sees half a file and an interrupted write leaves the old one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # the suffix stays: writers infer formats from it
    try:
        yield tmp
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """`path` with `data` (text or bytes), written whole or not at all."""
    with atomic_file(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
    return Path(path)
