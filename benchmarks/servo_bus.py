"""The emulated SO bus's speed: a 6-servo sync read through LeRobot's FeetechMotorsBus and through the Feetech
SDK, against the real bus's wire time at 1 Mbaud, and the emulator's CPU use while idle.

    .venv/bin/python benchmarks/servo_bus.py [--reads 500]

The wire-time reference is the bytes a 6-servo position sync read puts on a 1 Mbaud bus (a 14-byte
instruction and six 8-byte status packets, 10 bits a byte) with the servos' return delay at 0: 0.62 ms.
A real USB-serial adapter adds its own latency (1-16 ms for common latency-timer settings), which is
not modelled. Writes benchmarks/results/servo_bus.json with the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from smolmem.numerics import machine_record
from smolmem.servo.emulator import ServoBus, so_arm_servos

WIRE_MS = (14 + 6 * 8) * 10 / 1_000_000 * 1e3


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().split()
    return (int(fields[13]) + int(fields[14])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reads", type=int, default=500)
    p.add_argument("--idle-seconds", type=float, default=5.0)
    p.add_argument("--output", type=Path, default=Path("benchmarks/results/servo_bus.json"))
    args = p.parse_args()
    import scservo_sdk as scs
    from lerobot.motors import Motor, MotorNormMode
    from lerobot.motors.feetech import FeetechMotorsBus

    rows = {}
    with ServoBus(so_arm_servos()) as bus:
        port = scs.PortHandler(bus.port)
        port.openPort()
        port.setBaudRate(1_000_000)
        ph = scs.PacketHandler(0)
        reader = scs.GroupSyncRead(port, ph, 56, 2)
        for i in range(1, 7):
            reader.addParam(i)
        t = time.perf_counter()
        for _ in range(args.reads):
            assert reader.txRxPacket() == scs.COMM_SUCCESS
        rows["scservo_sdk GroupSyncRead"] = (time.perf_counter() - t) / args.reads * 1e3
        port.closePort()
        motors = {f"m{i}": Motor(i, "sts3215", MotorNormMode.RANGE_M100_100) for i in range(1, 7)}
        fb = FeetechMotorsBus(bus.port, motors)
        fb.connect(handshake=False)
        t = time.perf_counter()
        for _ in range(args.reads):
            fb.sync_read("Present_Position", normalize=False)
        rows["lerobot FeetechMotorsBus.sync_read"] = (time.perf_counter() - t) / args.reads * 1e3
        fb.disconnect(disable_torque=False)
        before, t = cpu_seconds(os.getpid()), time.perf_counter()
        time.sleep(args.idle_seconds)
        idle = (cpu_seconds(os.getpid()) - before) / (time.perf_counter() - t)
    result = {"machine": machine_record(), "reads": args.reads, "wire_ms_1mbaud": round(WIRE_MS, 3),
              "sync_read_ms": {k: round(v, 3) for k, v in rows.items()},
              "ratio_to_wire": {k: round(v / WIRE_MS, 2) for k, v in rows.items()},
              "idle_cpu_fraction": round(idle, 4)}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2))
    cpu = result["machine"]["cpu"]
    print(f"{cpu.get('model')} ({cpu.get('isa')})")
    print(f"{'6-servo position sync read':<40} {'ms':>7} {'x wire time':>12}")
    for k, v in rows.items():
        print(f"{k:<40} {v:>7.3f} {v / WIRE_MS:>12.2f}")
    print(f"{'1 Mbaud wire time (reference)':<40} {WIRE_MS:>7.3f} {1.0:>12.2f}")
    print(f"emulator idle: {100 * idle:.2f}% of a core over {args.idle_seconds:.0f} s")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
