"""MAVLink 2 message signing that verifies before it believes: one state per key per process.

The wire format is MAVLink's (a 13-byte signature block: link id, a 48-bit timestamp in 10 us
ticks since 2015-01-01 UTC, the first 6 bytes of SHA-256(key + packet)); pymavlink signs
outgoing packets. Incoming packets are checked here, not by pymavlink's ``check_signature``,
which (2.4.x) stores a packet's timestamp *before* it checks the signature: one forged packet with
a valid CRC, a garbage signature and timestamp 2^48-1 makes every genuine packet after it
"old", and the link is dead. Here a packet is:

1. refused unless its signature matches (nothing is stored);
2. refused if its timestamp is not newer than the last accepted one of its stream
   (link id, system, component), or, for a stream not seen before, more than 60 s older than the
   wall clock or the newest timestamp accepted (the MAVLink specification's rule; our own send
   timestamp, leased ahead after a restart, is not the yardstick);
3. accepted: then, and only then, the stream's timestamp is stored.

:class:`Signing` is shared by all links of a process that use one key, so a packet captured on
one link and replayed on another is refused like a replay on the same link. With a state file the
stream timestamps and our own send timestamp survive a restart: commands (COMMAND_LONG/INT,
SET_MODE, PARAM_SET) are written at once, everything else at most once a second and at close,
and our send timestamp is leased ahead (persisted 2 s in front, :data:`LEASE_TICKS`), so after a
restart it never goes back, and never runs far ahead of the wall clock either: peers adopt it, and a
ground station restarting from the wall clock with the same ids must not look like a replay. So a replayed ARM is refused by a restarted process; a setpoint accepted in the last second
before a hard kill (SIGKILL, power loss) could be replayed once after it.

Unsigned packets on a signed link are refused unless their message is listed in ``unsigned``
(MAVLink suggests RADIO_STATUS for radios that cannot sign). Every refusal is counted by reason
(:attr:`Signing.refused`) and surfaces as pymavlink's BAD_DATA "REASON: signature refused".
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
from collections import Counter
from pathlib import Path

from ibvs_common.mavlink_io import load_signing_key, mavutil

__all__ = ["Signing", "signing_of", "default_state_file", "TICKS_PER_S", "EPOCH_2015_S"]

log = logging.getLogger("ibvs_common.signing")
mav = mavutil.mavlink
TICKS_PER_S = 100_000
"""Signing timestamps count 10 us ticks."""
EPOCH_2015_S = 1_420_070_400
"""2015-01-01T00:00:00Z, the signing timestamps' epoch, in Unix seconds."""
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S
LEASE_TICKS = 2 * TICKS_PER_S
"""Our send timestamp is persisted this far ahead of the last one used (then rewritten), so after a
hard kill it never goes back. It is kept short: peers adopt our timestamp, and a peer that restarts
from the wall clock with the same ids is a replay until the wall clock passes what it adopted."""
_SAVE_EVERY_S = 1.0
_COMMANDS = frozenset({mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT, mav.MAVLINK_MSG_ID_SET_MODE,
                       mav.MAVLINK_MSG_ID_PARAM_SET})
_MAX_TIMESTAMP = (1 << 48) - 1
_WRAP_MARGIN_TICKS = 365 * 86400 * TICKS_PER_S


def default_state_file(key: bytes, role: str) -> Path:
    """Where ``role`` (``companion``, ``plant``) keeps the signing state of ``key``:
    ``$XDG_STATE_HOME/ibvs-sitl/signing-ROLE-HASH.json`` (``~/.local/state`` without it); HASH is
    8 hex digits of SHA-256 of the key, never the key."""
    base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "ibvs-sitl" / f"signing-{role}-{hashlib.sha256(key).hexdigest()[:8]}.json"


def _now_ticks(clock) -> int:
    return max(0, int((clock() - EPOCH_2015_S) * TICKS_PER_S))


class Signing:
    """The signing state of one key in one process; :meth:`attach` it to every link that uses the key.

    ``state_file``: where the state persists (None: memory only); ``unsigned``: message names
    accepted unsigned; ``clock``: Unix seconds (wall clock; signing timestamps are wall time)."""

    def __init__(self, key: bytes, state_file: str | Path | None = None, unsigned: tuple[str, ...] = (), clock=time.time):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key has 32 bytes")
        self.key = key
        self.state_file = Path(state_file) if state_file else None
        self.clock = clock
        self.unsigned_ids = frozenset(_message_id(name) for name in unsigned)
        self.refused: Counter = Counter()
        self.accepted = 0
        self.streams: dict[tuple[int, int, int], int] = {}
        self.newest = 0  # the newest timestamp accepted (10 us ticks)
        self.timestamp = _now_ticks(clock)
        self._lease = 0
        self._saved_at = -1e18
        self._dirty = False
        self._next_link_id = 0
        self._load()

    # ---- pymavlink hooks ------------------------------------------------------------------
    def attach(self, link) -> None:
        """Make ``link`` (a pymavlink ``mavfile``) sign with this state and verify with :meth:`verify`."""
        dialect = sys.modules[type(link.mav).__module__]
        link.mav.signing = _LinkSigning(self, self._next_link_id, dialect.MAVError)
        self._next_link_id = min(self._next_link_id + 1, 255)
        link.mav.check_signature = lambda msgbuf, system, component: self.verify(msgbuf, system, component, dialect.MAVError)

    def verify(self, msgbuf: bytearray, src_system: int, src_component: int, error=ValueError) -> bool:
        """Check one signed packet (the whole frame); True if accepted. A refusal raises ``error``
        (pymavlink's MAVError of the link's dialect, which pymavlink turns into BAD_DATA) with the reason."""
        digest = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            self._refuse("bad signature", error)
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        if last is not None and timestamp <= last:
            self._refuse("replayed or old signature timestamp", error)
        if last is None and timestamp + NEW_STREAM_WINDOW_TICKS < max(_now_ticks(self.clock), self.newest):
            self._refuse("new signed stream more than 60 s in the past", error)
        self.streams[stream] = timestamp
        self.newest = max(self.newest, timestamp)
        self.timestamp = max(self.timestamp, min(timestamp, _MAX_TIMESTAMP))
        self.accepted += 1
        self._dirty = True
        msg_id = msgbuf[7] | msgbuf[8] << 8 | msgbuf[9] << 16
        self._save_due(force=msg_id in _COMMANDS)
        return True

    def allow_unsigned(self, msg_id: int, error=ValueError) -> bool:
        """Whether an unsigned ``msg_id`` passes (only the listed messages do); else raises ``error``."""
        if msg_id in self.unsigned_ids:
            return True
        self._refuse("unsigned packet on a signed link", error)

    def _refuse(self, reason: str, error):
        self.refused[reason] += 1
        raise error(f"{reason}: signature refused")

    # ---- our send timestamp -----------------------------------------------------------------
    def next_timestamp(self, used: int) -> None:
        """pymavlink advanced our send timestamp to ``used``; it only ever goes forward."""
        self.timestamp = max(self.timestamp, used)
        if self.timestamp >= self._lease:
            self._save_due(force=True)

    # ---- persistence --------------------------------------------------------------------------
    def _load(self) -> None:
        if self.state_file is None or not self.state_file.exists():
            return
        try:
            state = json.loads(self.state_file.read_text())
            saved = int(state["timestamp"])
            streams = {(int(l), int(s), int(c)): int(t) for l, s, c, t in state["streams"]}
            if not all(0 <= t < _MAX_TIMESTAMP - _WRAP_MARGIN_TICKS for t in (saved, *streams.values())):
                raise ValueError(f"a timestamp beyond 2^48 - {_WRAP_MARGIN_TICKS // TICKS_PER_S // 86400} days "
                                 "(a forged or corrupt state: it would wrap)")
            self.timestamp = max(self.timestamp, saved)
            self.streams = streams
            self.newest = max(self.streams.values(), default=0)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"signing state file {self.state_file} is unreadable ({exc}); delete it only if "
                             "no replay is possible, it guards against replayed packets") from exc

    def _save_due(self, force: bool = False) -> None:
        now = time.monotonic()
        if self.state_file is not None and (force or (self._dirty and now - self._saved_at >= _SAVE_EVERY_S)):
            self.save()
            self._saved_at = now

    def save(self) -> None:
        """Write the state (atomically); our timestamp is written ``LEASE_TICKS`` ahead."""
        if self.state_file is None:
            return
        self._lease = self.timestamp + LEASE_TICKS
        state = {"timestamp": self._lease, "streams": [[*k, t] for k, t in sorted(self.streams.items())]}
        try:
            self.state_file.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.state_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(state))
            os.replace(tmp, self.state_file)
            self._dirty = False
        except OSError as exc:
            if not self.refused["state not saved"]:
                log.warning("event=signing_state_not_saved path=%s reason=%s", self.state_file, exc)
            self.refused["state not saved"] += 1


def _message_id(name: str) -> int:
    msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if msg_id is None:
        raise ValueError(f"unknown MAVLink message {name!r}")
    return msg_id


class _LinkSigning:
    """pymavlink's per-link signing record, with the timestamps kept by the shared :class:`Signing`."""

    def __init__(self, shared: Signing, link_id: int, error):  # noqa: D107 (fields set as pymavlink's are)
        self.__dict__.update(secret_key=shared.key, link_id=link_id, sign_outgoing=True, sig_count=0, badsig_count=0,
                             goodsig_count=0, unsigned_count=0, reject_count=0, _shared=shared)
        self.allow_unsigned_callback = lambda _mav, msg_id: shared.allow_unsigned(msg_id, error)

    @property
    def timestamp(self) -> int:
        return self._shared.timestamp

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._shared.next_timestamp(value)

    @property
    def stream_timestamps(self) -> dict:
        return self._shared.streams


def signing_of(key_file: str, state_file: str, unsigned: tuple[str, ...], role: str) -> Signing | None:
    """The :class:`Signing` a config asks for (None without a key file); ValueError names what is wrong."""
    if not key_file:
        return None
    key = load_signing_key(key_file)
    return Signing(key, state_file or default_state_file(key, role), unsigned)
