"""Helpers for the servo tests (a plain module: pytest gives every conftest the same name)."""

from __future__ import annotations


def connect_retrying(device, tries: int = 3) -> None:
    """`device.connect()` for LeRobot's own bus, robot and teleoperator classes, tried again if one reply was
    missed: on a loaded 2-core machine the kernel can deliver a pty's first bytes after the Feetech SDK's
    ~34 ms time-out, and LeRobot's connect has no retry of its own (smolmem's safe follower does)."""
    bus = getattr(device, "bus", device)
    for attempt in range(tries):
        try:
            device.connect()
            return
        except (ConnectionError, RuntimeError):
            if bus.port_handler.is_open:
                bus.port_handler.closePort()
            if attempt == tries - 1:
                raise


def retrying(call, *args, tries: int = 3):
    """`call(*args)` tried again when one reply was missed mid-run (a dropped status packet is a
    ConnectionError in LeRobot's bus, which does not retry a robot's reads): the same loaded-machine
    scheduling as above, not a fault the test is about."""
    for attempt in range(tries):
        try:
            return call(*args)
        except ConnectionError:
            if attempt == tries - 1:
                raise
    return None
