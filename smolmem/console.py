"""What smolmem's console shows: its own lines and bars; the libraries' chatter only when asked for (`-v`).

FFmpeg and SVT-AV1 print encoder statistics for every video ("[mp4 @ …] Starting second pass"), `datasets` a
`Map:` bar for every episode it writes, transformers loading bars and notices. `quiet_libraries()` keeps their
errors and drops the rest; it also marks the environment, so that the processes smolmem spawns (the demo's
recorder, evaluation workers: fresh interpreters) do the same by calling `quiet_like_parent()` first.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
from collections.abc import Iterator

QUIET_ENV = "SMOLMEM_QUIET"


def quiet_libraries() -> None:
    """Turn off the libraries' progress bars and statistics in this process and the ones it spawns."""
    os.environ[QUIET_ENV] = "1"
    os.environ.setdefault("SVT_LOG", "1")
    try:
        import av.logging

        av.logging.set_level(av.logging.ERROR)
        # LeRobot's encoders hand libav its own stderr logger back when they finish
        # (`restore_default_callback`), which prints at libav's level, not PyAV's
        av.logging.set_libav_level(av.logging.ERROR)
    except ImportError:
        pass
    try:
        import datasets

        datasets.disable_progress_bars()
    except ImportError:
        pass
    try:
        import transformers

        transformers.utils.logging.set_verbosity_error()  # loading bars and argument-style notices
        transformers.utils.logging.disable_progress_bar()
    except ImportError:
        pass


def quiet_like_parent() -> None:
    """In a spawned child: be as quiet as the process that started it."""
    if os.environ.get(QUIET_ENV) == "1":
        quiet_libraries()


@contextlib.contextmanager
def prints_to_log(logger: logging.Logger) -> Iterator[None]:
    """Lines a library prints (efficientnet's "Loaded pretrained weights", LeRobot's "Loading weights from local
    directory") go to `logger` at debug level instead of the console."""
    buffer = io.StringIO()
    try:
        with contextlib.redirect_stdout(buffer):
            yield
    finally:
        for line in buffer.getvalue().splitlines():
            if line.strip():
                logger.debug(line)
