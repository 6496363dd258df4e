"""One driver on a serial port at a time: the port is checked to exist, then locked for as long as a driver
talks on it.

Two programs on one servo bus (a `lerobot-teleoperate` left running beside a rollout) interleave their
packets, and each sees the other's replies as garbage or none at all ("There is no status packet"), which
looks like a wiring fault. The lock is the advisory `flock` that pyserial's `exclusive=True` takes, held on a
descriptor of its own, so that the Feetech SDK opens the port as it always does; a program that locks the same
way is refused with an error naming the port. Ports that are not device paths (Windows' `COM3`) are not checked.
"""

from __future__ import annotations

import logging
import os

from smolmem.errors import SmolMemError

logger = logging.getLogger(__name__)

PORT_HINT = ("`smolmem hw find` lists the ports with servos on them (Linux: /dev/ttyACM* or /dev/ttyUSB*; "
             "macOS: /dev/tty.usbmodem*)")


class PortLock:
    """The lock on one serial port; `acquire` before opening it, `release` after closing it."""

    def __init__(self, port: str):
        self.port = port
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        """Check that the port exists and that no other driver holds it; hold it until `release`."""
        if self._fd is not None or not self.port.startswith("/"):
            return
        if not os.path.exists(self.port):
            raise SmolMemError(f"there is no serial port {self.port}: is the arm's USB cable plugged in and its "
                               f"power on? {PORT_HINT}")
        try:
            import fcntl
        except ImportError:  # not POSIX: nothing to lock with
            return
        try:
            fd = os.open(self.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except PermissionError as err:
            raise SmolMemError(f"no permission to open {self.port}: add yourself to its group (Linux: `sudo usermod "
                               f"-aG dialout $USER`, then log in again)") from err
        except OSError as err:
            raise SmolMemError(f"{self.port} cannot be opened ({err.strerror}): {PORT_HINT}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            os.close(fd)
            raise SmolMemError(f"{self.port} is in use by another program driving the arm (a lerobot-teleoperate, "
                               "lerobot-record or smolmem command still running?): stop it first; two programs on "
                               "one bus garble each other's replies") from err
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.close(self._fd)
        except OSError:
            logger.debug("closing the lock on %s failed", self.port, exc_info=True)
        self._fd = None
