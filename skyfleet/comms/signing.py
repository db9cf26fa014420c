"""MAVLink 2 signing between agents: per-sender link keys, a signer, and a gate that checks
every incoming frame before anything of it is believed.

Keys. Each consortium member n signs its frames with its own 32-byte link key
``K_n = HMAC-SHA256(master, b"skyfleet-link-v1" ‖ u16 n)``, where ``master`` is derived by the
consortium's CA for one membership epoch (`skyfleet.trust.identity.Consortium.link_master`).
Every member is given the key table of the current members, so a receiver checks a frame from
system id n + 1 with K_n. A frame whose sender has no key (a Sybil identity, an evicted node,
an outsider on the radio) is dropped. Link signatures are symmetric: they keep out everyone
outside the consortium and every replay, but a member that holds the table could sign as
another member — what must be attributable (votes, checkpoints, transactions) also carries
the sender's Ed25519 signature, checked by the trust layer. The key table changes with the
membership epoch, so an evicted member's old keys stop working.

Gate. pymavlink's own check records a stream's timestamp *before* it checks the signature (so
one forged frame with a huge timestamp locks the genuine sender out), decodes unknown message
ids before any signature check, and keeps an unbounded stream table. `FrameGate` parses each
MAVLink 2 frame itself and, in this order, drops and counts (per reason, `DROP_REASONS`):
malformed or truncated frames and bad CRCs (``bad_data``), MAVLink 1 frames, unknown message
ids, unsigned frames, senders without a key, bad signatures, replays (timestamp not above the
stream's last), timestamps too far ahead of the receiver's clock (``future``), and new streams
beyond the table's bound; only a frame that passed every check updates its stream's timestamp.
Everything here is sans-IO: bytes and a clock in, messages out.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections.abc import Callable, Mapping
from typing import Any

KEY_DOMAIN = b"skyfleet-link-v1"
MAVLINK2_MAGIC = 0xFD
MAVLINK1_MAGIC = 0xFE
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
EPOCH_2015_S = 1_420_070_400
"""MAVLink signing timestamps count 10 µs units from 2015-01-01 00:00:00 UTC."""
NEW_STREAM_BEHIND_S = 60.0
"""A new stream may start at most this far behind the receiver's clock (the MAVLink signing
spec's one minute: an older first frame is a capture being replayed)."""
FUTURE_S = 5.0
"""A frame may be stamped at most this far ahead of the receiver's clock. The spec sets no
bound, but a stream only moves forward: a frame accepted far ahead locks its genuine sender out
until the clock catches up, so anyone holding a key (an insider, or a key that leaked) could
silence a sender for as long as the window. The swarm's senders stamp the receivers' own clock
(sim time on one epoch; in the field GPS time) plus 10 µs a frame, and frames arrive after
they were sent, so a few seconds is ample margin for clock error and a burst of frames."""

DROP_REASONS = (
    "bad_data",
    "mavlink1",
    "unknown_id",
    "unsigned",
    "unknown_sender",
    "bad_signature",
    "replay",
    "future",
    "streams_full",
)


def link_key(master: bytes, node: int) -> bytes:
    """Node `node`'s 32-byte link signing key for one membership epoch's `master`."""
    return hmac.new(master, KEY_DOMAIN + struct.pack(">H", node), hashlib.sha256).digest()


def link_keys(master: bytes, nodes: list[int] | tuple[int, ...]) -> dict[int, bytes]:
    """The key table a member is given: node id → link key, for the epoch's members."""
    return {n: link_key(master, n) for n in nodes}


def sysid_of(node: int) -> int:
    """MAVLink system id of node `node` (0-based): node + 1."""
    if not 0 <= node < 255:
        raise ValueError(f"node id {node}: expected 0 … 254 (MAVLink system ids 1 … 255)")
    return node + 1


def mavlink_timestamp(unix_s: float) -> int:
    """A signing timestamp (10 µs units since 2015) for a Unix time in seconds."""
    return max(int((unix_s - EPOCH_2015_S) * 100_000), 0)


class FrameSigner:
    """Packs messages of one node as signed MAVLink 2 frames.

    `now_s` returns the Unix time in seconds (wall time, or a simulation's clock mapped onto
    it); a frame's timestamp is the larger of that time and the last timestamp + 1, so it
    always increases, as the MAVLink signing spec requires.
    """

    def __init__(
        self,
        dialect: Any,
        node: int,
        key: bytes,
        now_s: Callable[[], float],
        *,
        component: int = 191,
        link_id: int = 0,
    ) -> None:
        self.mav = dialect.MAVLink(None, srcSystem=sysid_of(node), srcComponent=component)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id
        self._now_s = now_s
        self.sent = 0

    def pack(self, msg: Any) -> bytes:
        sig = self.mav.signing
        sig.timestamp = max(sig.timestamp, mavlink_timestamp(self._now_s()))
        frame = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sent += 1
        return frame


class FrameGate:
    """Checks incoming frames (see the module docstring) and decodes the ones that pass.

    `keys` maps node id → link key (`link_keys`); `now_s` is the receiver's Unix time. A frame
    may be at most `future_s` ahead of it (`FUTURE_S`); a new stream may start at most
    `behind_s` behind it (`NEW_STREAM_BEHIND_S`).
    At most `max_streams` streams are tracked, and at most `streams_per_sender` per sender, so
    one member cannot fill the table for the others.
    """

    def __init__(
        self,
        dialect: Any,
        keys: Mapping[int, bytes],
        now_s: Callable[[], float],
        *,
        future_s: float = FUTURE_S,
        behind_s: float = NEW_STREAM_BEHIND_S,
        max_streams: int = 1024,
        streams_per_sender: int = 4,
    ) -> None:
        self._map = dialect.mavlink_map
        self._mav = dialect.MAVLink(None)  # no key: it only parses, after the checks here
        self._keys = {sysid_of(n): k for n, k in keys.items()}
        self._now_s = now_s
        self._ahead = int(future_s * 100_000)
        self._behind = int(behind_s * 100_000)
        self.max_streams, self.streams_per_sender = max_streams, streams_per_sender
        self.streams: dict[tuple[int, int, int], int] = {}
        self._per_sender: dict[int, int] = {}
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.accepted = 0

    def set_keys(self, keys: Mapping[int, bytes]) -> None:
        """A new membership epoch's key table (streams of removed senders are forgotten)."""
        self._keys = {sysid_of(n): k for n, k in keys.items()}
        for key in [k for k in self.streams if k[1] not in self._keys]:
            del self.streams[key]
            self._per_sender[key[1]] -= 1

    def feed(self, data: bytes) -> list[Any]:
        """Every message in `data` (one datagram: one or more frames) that passes the checks."""
        out: list[Any] = []
        i = 0
        while i < len(data):
            n, reason, msg = self._frame(data, i)
            if reason:
                self.dropped[reason] += 1
            else:
                out.append(msg)
                self.accepted += 1
            if n <= 0:  # unparseable: the rest of the datagram cannot be framed
                break
            i += n
        return out

    def _frame(self, data: bytes, i: int) -> tuple[int, str, Any]:
        magic = data[i]
        if magic == MAVLINK1_MAGIC:
            return (8 + data[i + 1] if i + 1 < len(data) else 0), "mavlink1", None
        if magic != MAVLINK2_MAGIC or len(data) - i < HEADER_LEN:
            return 0, "bad_data", None
        plen, incompat = data[i + 1], data[i + 2]
        signed = bool(incompat & IFLAG_SIGNED)
        n = HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if len(data) - i < n or incompat & ~IFLAG_SIGNED:
            return 0, "bad_data", None
        frame = data[i : i + n]
        sysid, compid = frame[5], frame[6]
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        if msgid not in self._map:
            return n, "unknown_id", None
        if not signed:
            return n, "unsigned", None
        key = self._keys.get(sysid)
        if key is None:
            return n, "unknown_sender", None
        reason = self._check_signature(frame, key, sysid, compid)
        if reason:
            return n, reason, None
        try:
            msg = self._mav.decode(bytearray(frame))
        except Exception:  # pymavlink raises MAVError (and struct errors) on bad CRC / payload
            return n, "bad_data", None
        return n, self._record(frame, sysid, compid), msg

    def _check_signature(self, frame: bytes, key: bytes, sysid: int, compid: int) -> str:
        if not hmac.compare_digest(hashlib.sha256(key + frame[:-6]).digest()[:6], frame[-6:]):
            return "bad_signature"
        stamp = int.from_bytes(frame[-12:-6], "little")
        now = mavlink_timestamp(self._now_s())
        if stamp > now + self._ahead:
            return "future"
        last = self.streams.get((frame[-13], sysid, compid))
        if last is None:
            if stamp + self._behind < now:
                return "replay"  # a new stream from before the window: an old capture
            if len(self.streams) >= self.max_streams:
                return "streams_full"
            if self._per_sender.get(sysid, 0) >= self.streams_per_sender:
                return "streams_full"
        elif stamp <= last:
            return "replay"
        return ""

    def _record(self, frame: bytes, sysid: int, compid: int) -> str:
        """Only now, with the frame verified and decoded, does its stream move forward."""
        key = (frame[-13], sysid, compid)
        if key not in self.streams:
            self._per_sender[sysid] = self._per_sender.get(sysid, 0) + 1
        self.streams[key] = int.from_bytes(frame[-12:-6], "little")
        return ""


__all__ = [
    "DROP_REASONS",
    "FrameGate",
    "FrameSigner",
    "link_key",
    "link_keys",
    "mavlink_timestamp",
    "sysid_of",
]
