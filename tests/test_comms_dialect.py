"""The skyfleet MAVLink dialect: its ids against every dialect pymavlink ships, and golden bytes
of every message from an encoder written here from the MAVLink 2 specification (field order by
type size, trailing-zero truncation, CRC-16/MCRF4XX with CRC_EXTRA, the signature block) —
independent of pymavlink's generator."""

from __future__ import annotations

import hashlib
import re
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from skyfleet.comms import dialect

# type → (struct code, size) per the MAVLink 2 serialization spec
TYPES = {
    "uint8_t": ("B", 1),
    "int8_t": ("b", 1),
    "uint16_t": ("H", 2),
    "int16_t": ("h", 2),
    "uint32_t": ("I", 4),
    "int32_t": ("i", 4),
    "uint64_t": ("Q", 8),
    "int64_t": ("q", 8),
    "float": ("f", 4),
    "double": ("d", 8),
    "char": ("s", 1),
}


def x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, the MAVLink checksum (by the spec's accumulate step)."""
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


EXTENSIONS: dict[str, set[str]] = {}
"""Per message: the fields declared after its <extensions/> tag (MAVLink 2 extensions)."""


def fields_of(msg: ET.Element) -> list[tuple[str, str, int]]:
    """(base type, name, array length or 0) in declaration order; the names of the fields
    after <extensions/> go to `EXTENSIONS`."""
    out, ext = [], False
    extensions = EXTENSIONS.setdefault(msg.get("name", ""), set())
    for f in msg:
        if f.tag == "extensions":
            ext = True
            continue
        if f.tag != "field":
            continue
        m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", f.get("type", ""))
        assert m, f.get("type")
        out.append((m.group(1), f.get("name", ""), int(m.group(2) or 0)))
        if ext:
            extensions.add(f.get("name", ""))
    return out


def _base_count(fields, name: str) -> int:
    """How many of message `name`'s fields (declaration order) come before <extensions/>."""
    return len(fields) - len(EXTENSIONS.get(name, ()))


def wire_order(fields, name: str = ""):
    """The base fields sorted by element size, largest first (stable: declaration order within
    a size), then the extension fields in declaration order (the MAVLink 2 spec)."""
    n = _base_count(fields, name)
    return sorted(fields[:n], key=lambda f: -TYPES[f[0]][1]) + list(fields[n:])


def base_fields(fields, name: str):
    """The fields CRC_EXTRA covers: those before <extensions/>."""
    return fields[: _base_count(fields, name)]


def crc_extra(name: str, fields) -> int:
    crc = x25(name.encode() + b" ")
    for base, fname, n in wire_order(base_fields(fields, name)):
        crc = x25(f"{base} {fname} ".encode(), crc)
        if n:
            crc = x25(bytes([n]), crc)
    return (crc & 0xFF) ^ (crc >> 8)


def values_for(fields) -> dict:
    """Distinct, non-trivial values per field (j: declaration index)."""
    vals: dict = {}
    for j, (base, name, n) in enumerate(fields):
        code = TYPES[base][0]
        if n:
            vals[name] = (
                [(7 * j + 3 * k + 1) % 256 for k in range(n)]
                if code in "Bb"
                else [j + k / 4 for k in range(n)]
            )
        elif code in "fd":
            vals[name] = j + 0.25
        else:
            bits = 8 * TYPES[base][1]
            vals[name] = (0x5A5A5A5A5A5A5A5A >> (64 - bits)) - j
    return vals


def hand_frame(msgid: int, name: str, fields, vals: dict, seq: int, sysid: int, comp: int):
    payload = b""
    for base, fname, n in wire_order(fields, name):
        code = TYPES[base][0]
        if n:
            payload += struct.pack(f"<{n}{code}", *vals[fname])
        else:
            payload += struct.pack(f"<{code}", vals[fname])
    payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 drops trailing zero bytes
    header = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, seq, sysid, comp)
    header += struct.pack("<I", msgid)[:3]
    crc = x25(header[1:] + payload + bytes([crc_extra(name, fields)]))
    return header + payload + struct.pack("<H", crc)


def skyfleet_messages():
    root = ET.fromstring(dialect.xml_text())
    return [(int(m.get("id", "")), m.get("name", ""), fields_of(m)) for m in root.iter("message")]


def shipped_ids() -> dict[int, str]:
    import pymavlink.dialects.v10 as v10
    import pymavlink.dialects.v20 as v20

    ids: dict[int, str] = {}
    for folder in (Path(v10.__file__).parent, Path(v20.__file__).parent):
        for xml in folder.glob("*.xml"):
            for m in ET.parse(xml).getroot().iter("message"):
                ids[int(m.get("id", ""))] = f"{xml.name}:{m.get('name')}"
    return ids


def test_ids_in_the_private_range_and_unused_by_every_shipped_dialect() -> None:
    msgs = skyfleet_messages()
    assert len(msgs) == 19
    assert len({i for i, _, _ in msgs}) == len(msgs)
    taken = shipped_ids()
    assert len(taken) > 300  # the scan saw the shipped dialects
    for msgid, name, _ in msgs:
        assert msgid in dialect.ID_RANGE, name
        assert msgid not in taken, f"{name} ({msgid}) collides with {taken.get(msgid)}"
    # and nothing else pymavlink ships sits in skyfleet's range
    assert not [k for k in taken if k in dialect.ID_RANGE]


def test_every_payload_fits_one_mavlink2_frame() -> None:
    for _, name, fields in skyfleet_messages():
        size = sum(TYPES[b][1] * max(n, 1) for b, _, n in fields)
        assert size <= 255, (name, size)


def test_the_generated_module_holds_the_dialect_and_common() -> None:
    mod = dialect.load()
    assert dialect.load() is mod  # loaded once per process
    for msgid, name, fields in skyfleet_messages():
        cls = mod.mavlink_map[msgid]
        assert cls.msgname == name
        assert cls.crc_extra == crc_extra(name, fields)
    assert mod.mavlink_map[0].msgname == "HEARTBEAT"  # common.xml came along
    assert mod.mavlink_map[84].msgname == "SET_POSITION_TARGET_LOCAL_NED"


@pytest.mark.parametrize("msgid,name,fields", skyfleet_messages(), ids=lambda v: str(v))
def test_golden_bytes_round_trip(msgid, name, fields) -> None:
    mod = dialect.load()
    vals = values_for(fields)
    mav = mod.MAVLink(None, srcSystem=7, srcComponent=191)
    mav.seq = 42
    encode = getattr(mav, f"{name.lower()}_encode")
    msg = encode(**{k: bytes(v) if _is_bytes(fields, k) else v for k, v in vals.items()})
    frame = bytes(msg.pack(mav))
    assert frame == hand_frame(msgid, name, fields, vals, 42, 7, 191)
    back = mod.MAVLink(None).decode(bytearray(frame))
    assert back.get_msgId() == msgid
    for base, fname, n in fields:
        got = getattr(back, fname)
        want = vals[fname]
        if _is_bytes(fields, fname):
            got = list(got) + [0] * (n - len(got))  # decode strips trailing zero bytes
        if TYPES[base][0] in "fd":
            assert got == pytest.approx(want, rel=1e-7), fname
        else:
            assert got == want, fname


def _is_bytes(fields, fname: str) -> bool:
    return any(f == fname and b == "uint8_t" and n for b, f, n in fields)


def test_signature_block_by_hand() -> None:
    """A signed frame: link id, 48-bit timestamp, first 6 bytes of SHA-256(key ‖ frame)."""
    from skyfleet.comms.signing import FrameSigner

    mod = dialect.load()
    key = bytes(range(32))
    signer = FrameSigner(mod, node=3, key=key, now_s=lambda: 1_420_070_400 + 2.0, link_id=5)
    digest = bytes(range(32))
    msg = mod.MAVLink_sky_pbft_checkpoint_message(9, 3, digest, bytes(64))
    frame = signer.pack(msg)
    assert frame[2] == 0x01  # incompat flag: signed
    assert frame[5] == 4  # node 3 is system 4
    assert frame[-13] == 5
    assert int.from_bytes(frame[-12:-6], "little") == 200_000  # 2 s in 10 µs units
    assert frame[-6:] == hashlib.sha256(key + frame[:-6]).digest()[:6]
    assert signer.pack(msg)[-12:-6] == (200_001).to_bytes(6, "little")  # strictly increasing


def test_the_hand_encoder_matches_published_crc_extras() -> None:
    """Anchor the encoder above to values published with the MAVLink spec (common.xml):
    ATTITUDE (id 30) has CRC_EXTRA 39, SET_POSITION_TARGET_LOCAL_NED (id 84) 143."""
    import pymavlink.dialects.v20 as v20

    common = ET.parse(Path(v20.__file__).parent / "common.xml").getroot()
    by_name = {m.get("name"): m for m in common.iter("message")}

    def base_fields(name):  # extension fields do not enter CRC_EXTRA
        out = []
        for el in by_name[name]:
            if el.tag == "extensions":
                break
            if el.tag == "field":
                m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", el.get("type", ""))
                out.append((m.group(1), el.get("name"), int(m.group(2) or 0)))
        return out

    assert crc_extra("ATTITUDE", base_fields("ATTITUDE")) == 39
    assert (
        crc_extra("SET_POSITION_TARGET_LOCAL_NED", base_fields("SET_POSITION_TARGET_LOCAL_NED"))
        == 143
    )
