"""Feetech's serial protocol (STS/SMS, protocol 0): packet framing, checksum, instructions and status error
bits, and a stream parser that survives noise, partial packets and bad checksums.

Instruction packet `FF FF ID LEN INSTR P... CHK`, status packet `FF FF ID LEN ERR P... CHK`, with
LEN = number of parameters + 2 and CHK = ~(ID + LEN + INSTR/ERR + sum(P)) & 0xFF.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE
PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x82, 0x83
INSTRUCTIONS = {PING: "PING", READ: "READ", WRITE: "WRITE", REG_WRITE: "REG_WRITE", ACTION: "ACTION", RESET: "RESET",
                SYNC_READ: "SYNC_READ", SYNC_WRITE: "SYNC_WRITE"}

# status error bits
ERR_VOLTAGE, ERR_ANGLE, ERR_OVERHEAT, ERR_OVERCURRENT, ERR_OVERLOAD = 0x01, 0x02, 0x04, 0x08, 0x20
ERROR_NAMES = {ERR_VOLTAGE: "input voltage", ERR_ANGLE: "angle sensor", ERR_OVERHEAT: "overheat",
               ERR_OVERCURRENT: "over-current", ERR_OVERLOAD: "overload"}


def checksum(body: bytes) -> int:
    return (~sum(body)) & 0xFF


def packet(servo_id: int, code: int, params: bytes = b"") -> bytes:
    """An instruction (code = instruction) or status (code = error bits) packet."""
    body = bytes([servo_id, len(params) + 2, code]) + bytes(params)
    return HEADER + body + bytes([checksum(body)])


def error_text(error: int) -> str:
    return ", ".join(name for bit, name in ERROR_NAMES.items() if error & bit) or "none"


@dataclass(frozen=True)
class Packet:
    servo_id: int
    code: int  # instruction, or error bits for a status packet
    params: bytes


class PacketParser:
    """Splits a byte stream into packets; skips bytes until a header, drops packets with a bad checksum."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.dropped = 0  # packets with a bad checksum

    def feed(self, data: bytes) -> list[Packet]:
        self.buffer += data
        out = []
        while True:
            start = self.buffer.find(HEADER)
            if start < 0:
                del self.buffer[:-1]  # keep a trailing 0xFF that may begin a header
                return out
            del self.buffer[:start]
            if len(self.buffer) < 4:
                return out
            if self.buffer[2] == 0xFF:  # no servo has ID 0xFF: a stray 0xFF before the real header
                del self.buffer[:1]
                continue
            length = self.buffer[3]
            if length < 2:
                del self.buffer[:2]
                continue
            end = 4 + length
            if len(self.buffer) < end:
                return out
            body = bytes(self.buffer[2:end - 1])
            if checksum(body) != self.buffer[end - 1]:
                self.dropped += 1
                del self.buffer[:2]
                continue
            out.append(Packet(body[0], body[2], body[3:]))
            del self.buffer[:end]
