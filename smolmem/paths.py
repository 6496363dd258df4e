"""Where smolmem's files live and how they are written: the data folders that ship with the package, the cache,
whole-or-nothing writes of files and folders, and the check that a folder can take a job's output."""

from __future__ import annotations

import os
import shutil
import tempfile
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


@contextmanager
def atomic_folder(folder: str | Path, merge: bool = False) -> Iterator[Path]:
    """Write a folder's files into the yielded temporary sibling; when the block finishes without an error they
    replace `folder` whole (or, with `merge`, each file replaces its namesake and the others stay), so an
    interrupted save leaves the previous folder as it was."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        yield tmp
        if merge:
            folder.mkdir(exist_ok=True)
            for f in tmp.iterdir():
                f.replace(folder / f.name)
        elif folder.exists():
            old = folder.with_name(f".{folder.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            folder.rename(old)
            tmp.rename(folder)
            shutil.rmtree(old)
        else:
            tmp.rename(folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def preflight_folder(folder: str | Path, need_mb: float, option: str, what: str = "this job") -> None:
    """Fail before any work if `folder` cannot be written to or has less than `need_mb` free, naming the
    command-line `option` that chooses another one."""
    from smolmem.errors import SmolMemError

    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise SmolMemError(f"cannot write to {folder} ({err.strerror}): choose {option} in a folder you can "
                           "write to") from err
    free_mb = shutil.disk_usage(folder).free / 2**20
    if free_mb < need_mb:
        raise SmolMemError(f"only {free_mb:.0f} MB free at {folder}; {what} needs about {need_mb:.0f} MB: free some "
                           f"space or choose another {option}")


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """`path` with `data` (text or bytes), written whole or not at all."""
    with atomic_file(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
    return Path(path)
