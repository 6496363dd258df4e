"""A demo dataset recorded in a second process beside the first training, with a progress bar the parent updates:
one recording keeps only ~1.2 of the two cores busy. Ctrl-C or `stop()` keeps the episodes it finished."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

from smolmem.errors import SmolMemError


def _record_child(cfg, done, errors) -> None:
    """A spawned process's recording; its progress goes to `done`, a failure's message to `errors`."""
    from smolmem.console import quiet_like_parent
    from smolmem.sim.record import record_dataset

    quiet_like_parent()

    def progress(n: int, _total: int, _kept: bool) -> None:
        done.value = n

    try:
        record_dataset(cfg, progress=progress)
    except KeyboardInterrupt:  # the parent stopped it, or Ctrl-C: every finished episode is kept
        raise SystemExit(130) from None
    except Exception as err:  # noqa: BLE001 - the parent reports it
        errors.put(f"{type(err).__name__}: {err}")
        raise SystemExit(1) from None


class BackgroundRecording:
    """A dataset recorded in a second process, with a progress bar the parent updates. The process is spawned,
    so a script that runs a `Demo` itself needs Python's `if __name__ == "__main__":` guard (the CLI has it)."""

    def __init__(self, cfg, desc: str):
        import multiprocessing as mp

        from tqdm import tqdm

        ctx = mp.get_context("spawn")  # a fresh interpreter: MuJoCo's GL context and torch threads are its own
        self.root = Path(cfg.root)
        self.done, self.errors = ctx.Value("i", 0), ctx.Queue()
        self.bar = tqdm(total=cfg.episodes, desc=desc, unit="ep", position=1)
        self.process = ctx.Process(target=_record_child, args=(cfg, self.done, self.errors), daemon=True)
        self.started = time.perf_counter()
        self.seconds: float | None = None  # how long it recorded, once it has ended
        self.process.start()
        self._watch = threading.Thread(target=self._follow, daemon=True)
        self._watch.start()

    def _follow(self) -> None:
        while self.process.is_alive():
            self.process.join(timeout=1.0)
            self.bar.update(self.done.value - self.bar.n)
        self.seconds = time.perf_counter() - self.started
        self.bar.close()

    def wait(self) -> None:
        self.process.join()
        self._watch.join()  # it updates and closes the bar
        if self.process.exitcode != 0:
            why = self.errors.get() if not self.errors.empty() else f"exit code {self.process.exitcode}"
            raise SmolMemError(f"recording the PickPlace demonstrations into {self.root} failed ({why}); re-run "
                               "the same command to resume it")

    def stop(self) -> None:
        """Interrupt it as Ctrl-C would: the episodes it finished are kept for a resume."""
        if self.process.is_alive():
            os.kill(self.process.pid, signal.SIGINT)
        self.process.join(timeout=60)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        self._watch.join()  # it closes the bar

    def totals(self) -> dict:
        info = json.loads((self.root / "meta" / "info.json").read_text())
        return {"episodes": info["total_episodes"], "frames": info["total_frames"]}
