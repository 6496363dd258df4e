"""`smolmem hw emulate`: an emulated SO-100/SO-101 servo bus (optionally driving the MuJoCo twin) on a serial
device path that LeRobot's `so101_follower` / `so100_follower` and leaders open like a real arm's."""

from __future__ import annotations

import json
import signal
import sys
import threading
from pathlib import Path

from smolmem.errors import SmolMemError


def add_parser(sub) -> None:
    p = sub.add_parser("hw", help="servo-bus tools: an emulated SO arm on a serial port")
    s = p.add_subparsers(dest="hw_command", required=True, metavar="SUBCOMMAND")
    e = s.add_parser("emulate", help="serve an emulated SO-100/SO-101 bus of STS3215 servos on a pseudo-terminal",
                     description="Prints the port's path on the first line (the leader's on the second with "
                                 "--leader) and serves until Ctrl-C. Idle, it uses no CPU.")
    e.add_argument("--arm", default="so101", choices=["so101", "so100"], help="default so101")
    e.add_argument("--twin", action="store_true", help="goals drive the MuJoCo twin; readings come from its joints")
    e.add_argument("--task", default="PickPlace", help="the twin's scene with --twin (default PickPlace)")
    e.add_argument("--calibration", type=Path, default=None,
                   help="a LeRobot calibration .json to preload into the servos' EEPROM (default: the twin's ranges)")
    e.add_argument("--write-calibration", metavar="ID", default=None,
                   help="also write the calibration for robot id ID where LeRobot looks for it "
                        "(so lerobot-teleoperate --robot.id=ID needs no calibration step)")
    e.add_argument("--leader", action="store_true", help="a second bus for the leader arm (second line)")
    e.add_argument("--motor-voltage", type=float, default=7.4, choices=[7.4, 12.0],
                   help="the STS3215 variant: 7.4 (the kit's, on a 5 V supply; default) or 12 (on 12 V)")
    e.add_argument("--supply", type=float, default=None, help="supply voltage the servos read (default: the variant's)")
    e.add_argument("--fault", action="append", default=[], metavar="ID:KIND[=VALUE]",
                   help="inject a fault into servo ID: silent (silent=N: its next N replies only), bad_checksum, partial, "
                        "id_clash, wrong_model, wrong_firmware, overheat, low_voltage, high_voltage, overload, stall (repeat)")
    e.set_defaults(func=cmd_emulate)
    d = s.add_parser("doctor", help="check every servo on a port: model, firmware, voltage, temperature, limits",
                     description="Pings IDs 1-6 (or --ids) and prints a table with a verdict and the fix per servo. "
                                 "Exit code 1 if any servo needs attention.")
    d.add_argument("--port", required=True, help="the arm's serial port (smolmem hw find lists them)")
    d.add_argument("--ids", default="1,2,3,4,5,6", help="servo IDs to check (default 1-6)")
    d.add_argument("--motor-voltage", type=float, default=7.4, choices=[7.4, 12.0],
                   help="the STS3215 variant: 7.4 (the SO-101 kit's, on a 5 V supply; default) or 12")
    d.add_argument("--json", action="store_true", help="print the reports as JSON")
    d.set_defaults(func=cmd_doctor)
    a = s.add_parser("align", help="record how this arm's readings differ from the twin's (offsets, gripper scale)",
                     description="Asks you to hold the arm in the twin's zero pose (LeRobot's calibration pose: "
                                 "upper arm straight up, forearm and gripper pointing forward, wrist level), then "
                                 "to close and open the gripper, and writes <id>.twin_alignment.json beside the "
                                 "arm's LeRobot calibration. --robot.twin_alignment=true on smolmem_so101_follower "
                                 "and `smolmem curate align` use it.")
    a.add_argument("--port", required=True, help="the arm's serial port")
    a.add_argument("--id", required=True, help="the arm's LeRobot id (its calibration file's name)")
    a.add_argument("--calibration-dir", type=Path, default=None, help="default: LeRobot's calibration folder")
    a.set_defaults(func=cmd_align)
    u = s.add_parser("setup", help="give each servo its ID and 1 Mbaud, one servo on the bus at a time",
                     description="For each motor (gripper first, as lerobot-setup-motors asks), connect that servo "
                                 "alone to the controller board; it is found at any baud rate and given LeRobot's "
                                 "ID for it. Refused, with nothing written, when more than one servo answers or "
                                 "replies collide (two servos with one ID), or the servo is not an STS3215.")
    u.add_argument("--port", required=True, help="the controller board's serial port (smolmem hw find lists them)")
    u.add_argument("--motor", action="append", default=[], choices=list(_motors()),
                   help="set up only this motor (repeat; default all six, gripper first)")
    u.add_argument("--yes", action="store_true", help="do not wait for ENTER before each motor (the servo is "
                                                      "already connected alone)")
    u.set_defaults(func=cmd_setup)
    f = s.add_parser("find", help="find the serial ports where SO-arm servos answer (no unplugging needed)")
    f.add_argument("--ports", default=None, help="comma-separated ports to try (default: every USB serial port)")
    f.set_defaults(func=cmd_find)


def _motors() -> tuple[str, ...]:
    from smolmem.schema import MOTOR_NAMES

    return MOTOR_NAMES


def parse_fault(text: str):
    from smolmem.servo.emulator import FAULT_KINDS, Fault

    try:
        sid, rest = text.split(":", 1)
        kind, _, value = rest.partition("=")
        if kind not in FAULT_KINDS:
            raise ValueError
        return int(sid), Fault(kind, float(value) if value else None)
    except ValueError as err:
        raise SmolMemError(f"--fault {text!r} is not ID:KIND[=VALUE] with KIND one of {', '.join(FAULT_KINDS)}") from err


def cmd_emulate(args) -> int:
    from smolmem.servo.emulator import ServoBus, so_arm_servos
    from smolmem.servo.twin_coupling import TwinCoupling, twin_calibration

    if args.calibration:
        try:
            calibration = json.loads(args.calibration.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise SmolMemError(f"cannot read calibration {args.calibration}: {err}") from err
    else:
        calibration = twin_calibration(args.arm)
    faults = [parse_fault(f) for f in args.fault]
    coupling = TwinCoupling(args.arm, args.task, calibration) if args.twin else None
    servos = so_arm_servos(calibration=calibration, motor_voltage=args.motor_voltage, supply=args.supply,
                           present=dict.fromkeys(calibration, 2048))
    for sid, fault in faults:
        if sid not in servos:
            raise SmolMemError(f"--fault names servo {sid}: the arm has IDs 1-6")
        servos[sid].add_fault(fault)
    buses = [ServoBus(servos, coupling)]
    if args.leader:
        buses.append(ServoBus(so_arm_servos(calibration=calibration, motor_voltage=args.motor_voltage,
                                            supply=args.supply)))
    if args.write_calibration:
        from lerobot.robots.so_follower import SO101Follower
        from lerobot.teleoperators.so_leader import SO101Leader
        from lerobot.utils.constants import HF_LEROBOT_CALIBRATION

        # where LeRobot's SO classes look (their `name`, the same for SO-100 and SO-101 in LeRobot 0.6.1)
        kinds = [("robots", SO101Follower.name)] + ([("teleoperators", SO101Leader.name)] if args.leader else [])
        for group, name in kinds:
            path = Path(HF_LEROBOT_CALIBRATION) / group / name / f"{args.write_calibration}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(calibration, indent=4))
            print(f"calibration: {path}", file=sys.stderr)
    for bus in buses:
        print(bus.port, flush=True)
    print(f"serving an emulated {args.arm} bus{' coupled to the twin' if coupling else ''}"
          f"{' and a leader bus' if args.leader else ''}; Ctrl-C stops", file=sys.stderr, flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # also when started in the background, where SIGINT is ignored
        signal.signal(sig, lambda *_: stop.set())
    try:
        stop.wait()
    finally:
        for bus in buses:
            bus.close()
    print("stopped", file=sys.stderr)
    return 0


def cmd_doctor(args) -> int:
    from smolmem.servo.doctor import examine, format_reports, report_dicts

    try:
        ids = [int(i) for i in args.ids.split(",") if i.strip()]
    except ValueError as err:
        raise SmolMemError(f"--ids {args.ids!r} is not a comma-separated list of numbers") from err
    reports = examine(args.port, ids, args.motor_voltage)
    print(json.dumps(report_dicts(reports), indent=2) if args.json else format_reports(args.port, reports))
    return 0 if all(r.verdict == "ok" for r in reports) else 1


def cmd_setup(args) -> int:
    from smolmem.servo.motor_setup import setup_servo

    motors = args.motor or list(reversed(_motors()))
    for motor in motors:
        if not args.yes:
            input(f"Connect the controller board to the '{motor}' servo only (unplug the others) and press ENTER.")
        r = setup_servo(args.port, motor)
        print(f"{motor}: ID {r.old.servo_id} at {r.old.baudrate} baud -> ID {r.servo_id} at {r.baudrate} baud")
    return 0


def cmd_find(args) -> int:
    from smolmem.servo.doctor import find_arms

    ports = [p for p in (args.ports or "").split(",") if p] or None
    found = find_arms(ports)
    arms = {p: ids for p, ids in found.items() if ids}
    if not arms:
        print("no servos answered on " + (", ".join(found) or "any serial port") + ": is the arm powered and its "
              "USB cable plugged in? (on Linux: are you in the dialout group?)")
        return 1
    for port, ids in arms.items():
        kind = "an SO arm (IDs 1-6)" if ids == list(range(1, 7)) else f"servos {ids}"
        print(f"{port}: {kind}")
    return 0


def cmd_align(args) -> int:
    from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig

    from smolmem.servo.alignment import TwinAlignment, alignment_path

    robot = SO101Follower(SO101FollowerConfig(port=args.port, id=args.id, calibration_dir=args.calibration_dir))
    if not robot.calibration_fpath.is_file():
        raise SmolMemError(f"no LeRobot calibration for arm '{args.id}' ({robot.calibration_fpath}): run "
                           f"lerobot-calibrate --robot.type=so101_follower --robot.port={args.port} --robot.id={args.id}")
    robot.bus.connect()
    try:
        robot.bus.disable_torque()  # the arm is moved by hand
        input("Hold the arm in the twin's zero pose: upper arm straight up, forearm and gripper pointing forward, "
              "wrist level. Press ENTER.")
        zero = robot.bus.sync_read("Present_Position")
        input("Close the gripper fully. Press ENTER.")
        closed = robot.bus.sync_read("Present_Position")["gripper"]
        input("Open the gripper fully. Press ENTER.")
        opened = robot.bus.sync_read("Present_Position")["gripper"]
    finally:
        robot.bus.disconnect(disable_torque=True)
    alignment = TwinAlignment.from_readings({m: v for m, v in zero.items() if m != "gripper"}, closed, opened)
    path = alignment.save(alignment_path(robot.calibration_fpath))
    for motor, off in alignment.offsets.items():
        print(f"  {motor:<14} {off:+6.1f} deg")
    print(f"  gripper        {closed:.1f} (closed) .. {opened:.1f} (open) -> twin 0..100")
    print(f"alignment: {path}")
    return 0
