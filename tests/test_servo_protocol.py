"""The virtual servo's framing code against dynamixel_sdk's own (two implementations)."""

from __future__ import annotations

import random

from dynamixel_sdk import Protocol2PacketHandler

from rig import dxl_table as T
from rig.simulated.protocol import PacketParser, build_packet, crc16, stuff, unstuff


def test_crc_matches_the_sdk() -> None:
    rng = random.Random(1)
    ph = Protocol2PacketHandler()
    for n in (0, 1, 7, 64, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc16(data) == ph.updateCRC(0, list(data), n)
    # The e-manual's PING example: FF FF FD 00 01 03 00 01 -> CRC 19 4E.
    assert crc16(bytes.fromhex("fffffd0001030001")) == 0x4E19


def test_stuffing_round_trip_and_matches_the_sdk() -> None:
    ph = Protocol2PacketHandler()
    payload = bytes((T.INST_WRITE, 116, 0, 0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFF, 0xFD))
    stuffed = stuff(payload)
    assert stuffed.count(b"\xff\xff\xfd\xfd") == 2
    assert unstuff(stuffed) == payload
    # The SDK's addStuffing (its return value) agrees byte for byte.
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 1, len(payload) + 2, 0, *payload, 0, 0]
    sdk = ph.addStuffing(pkt)
    assert bytes(sdk[7:-2]) == stuffed
    assert build_packet(1, payload[0], payload[1:])[7:-2] == stuffed


def test_parser_resyncs_after_garbage_and_split_reads() -> None:
    a = build_packet(1, T.INST_PING, b"")
    b = build_packet(2, T.INST_READ, bytes((132, 0, 4, 0)))
    bad = bytearray(build_packet(3, T.INST_PING, b""))
    bad[-1] ^= 0xFF
    stream = b"\x00\xff\x13" + a + b"\xff\xff" + b + bytes(bad)
    parser = PacketParser()
    got = []
    for i in range(0, len(stream), 3):
        got += parser.feed(stream[i : i + 3])
    assert [(p.id, p.instruction, p.crc_ok) for p in got] == [
        (1, T.INST_PING, True),
        (2, T.INST_READ, True),
        (3, T.INST_PING, False),
    ]
    assert got[1].params == bytes((132, 0, 4, 0))
