"""Packet framing and the control table's encodings."""

import pytest

from smolmem.servo import control_table as ct
from smolmem.servo import protocol as pr


def test_the_parser_survives_noise_split_packets_and_bad_checksums():
    good = pr.packet(3, pr.READ, bytes([56, 2]))
    bad = good[:-1] + bytes([good[-1] ^ 1])
    parser = pr.PacketParser()
    out = parser.feed(b"\x00\x13\xff" + good[:4])
    assert out == []
    out = parser.feed(good[4:] + bad + pr.packet(pr.BROADCAST_ID, pr.PING))
    assert [(p.servo_id, p.code, p.params) for p in out] == [(3, pr.READ, bytes([56, 2])), (0xFE, pr.PING, b"")]
    assert parser.dropped == 1


def test_checksum_matches_the_manuals_example():
    # PING servo 1: FF FF 01 02 01 FB
    assert pr.packet(1, pr.PING) == bytes.fromhex("ffff010201fb")


@pytest.mark.parametrize("name,value", [("Present_Position", -1234), ("Homing_Offset", -2047), ("Present_Load", -1000),
                                        ("Goal_Position", 4095), ("Homing_Offset", 1500)])
def test_sign_magnitude_round_trips(name, value):
    f = ct.FIELDS[name]
    data = ct.encode(f, value)
    assert ct.decode(f, data) == value
    if value < 0:
        assert data[f.sign_bit // 8] & (1 << (f.sign_bit % 8))


def test_factory_table_is_an_sts3215():
    t = ct.factory_table(4)
    assert t[5] == 4 and int.from_bytes(t[3:5], "little") == 777 and t[55] == 1
