"""The few messages of a lockstep exchange, read and sent without pymavlink's generic code.

pymavlink's generated parser costs ~15 us a message in CPython (buffer bookkeeping, header
objects, a message object with a dozen attributes) and its packer ~8 us, the largest single
items of a lockstep exchange on both sides.

:func:`send` packs a :data:`HOT` message as pymavlink's ``<name>_send`` would, byte for byte
(MAVLink 2, trailing zeros of the payload cut, the link's sequence number, its send callback
called, e.g. a tlog's), straight from the message class's struct layout; on a signing link it
calls pymavlink's.

:func:`messages` reads every datagram waiting on a pymavlink UDP link and yields its messages
in order, as a loop over ``link.recv_msg()`` would:

* an unsigned MAVLink 2 frame of a :data:`HOT` type, complete and with a good CRC (the
  message's CRC extra), on a link that verifies no signatures, is unpacked here with the
  struct layout of pymavlink's own message class: a :class:`FastMessage` with the same field
  names and values (arrays as lists), ``get_type()``, ``get_srcSystem()``, ``get_msgbuf()``;
* every other frame, and everything after bytes that do not start a complete MAVLink 2 frame,
  goes through pymavlink's parser unchanged (signing, BAD_DATA, unknown ids, MAVLink 1);
  pymavlink consumes a complete frame whole whatever its content, so handing it frame by frame
  gives what it would give for the whole datagram.

Links that are not UDP, that verify signatures, or whose pymavlink buffer holds part of a
frame are read with ``recv_msg()`` as before. ``tests/ibvs_common/test_mavlink_fastpath.py``
checks the result field for field against pymavlink on every hot message.
"""

from __future__ import annotations

import struct
from typing import Iterator

from ibvs_common.mavlink_io import mavutil

__all__ = ["HOT", "FastMessage", "messages", "decode_frame", "send"]

mav = mavutil.mavlink
HOT = (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_CAMERA_TRIGGER,
       mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET)
"""The message ids of the lockstep exchange (IMU sample, attitude, frame announcement, setpoints)."""

_MAGIC_V2 = 0xFD
_HEADER_LEN = 10
_CRC_LEN = 2
_SIGNATURE_LEN = 13
_crc16 = mav.x25crc  # pymavlink's CRC-16/MCRF4XX (fastcrc's C code when installed)
_crc_unpack = struct.Struct("<H").unpack_from
_pack_header = struct.Struct("<BBBBBBBHB").pack
_pack_crc = struct.Struct("<H").pack


class FastMessage:
    """A decoded message with pymavlink's field names and accessors (see the module docstring)."""

    def __init__(self, name: str, fields: dict, msgbuf: bytes, seq: int, system: int, component: int):
        self.__dict__.update(fields)
        self._type, self._msgbuf, self._seq, self._system, self._component = name, msgbuf, seq, system, component
        self._fieldnames = list(fields)

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:
        return self._system

    def get_srcComponent(self) -> int:
        return self._component

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytes:
        return self._msgbuf

    def to_dict(self) -> dict:
        return {"mavpackettype": self._type, **{name: self.__dict__[name] for name in self._fieldnames}}

    def __repr__(self) -> str:
        return f"{self._type} {self.to_dict()}"


class _Layout:
    """Where each field of a pymavlink message class sits in its wire struct."""

    def __init__(self, cls):
        self.name, self.crc_extra, self.unpack = cls.msgname, bytes([cls.crc_extra]), cls.unpacker.unpack
        self.pack, self.size, self.send_method = cls.unpacker.pack, cls.unpacker.size, cls.msgname.lower() + "_send"
        lengths = cls.lengths
        self.fields = []  # (name, first flat index, array length or 0), in pymavlink's field order
        for i, name in enumerate(cls.fieldnames):
            order = cls.orders[i]
            self.fields.append((name, sum(lengths[:order]), cls.array_lengths[order]))
        # (argument index of the send method, array length or 0), in wire order
        self.wire = [(cls.fieldnames.index(name), cls.array_lengths[w]) for w, name in enumerate(cls.ordered_fieldnames)]

    def payload(self, args: tuple) -> bytes:
        """The wire payload of a send method's arguments (extensions left out are zero), trailing
        zeros cut as MAVLink 2 does (one byte at least)."""
        flat = []
        for index, n in self.wire:
            value = args[index] if index < len(args) else ([0] * n if n else 0)
            if n:
                flat.extend(value)
            else:
                flat.append(value)
        return self.pack(*flat).rstrip(b"\0") or b"\0"

    def values(self, payload: bytes) -> dict:
        flat = self.unpack(payload + bytes(self.size - len(payload)) if len(payload) < self.size else payload[:self.size])
        return {name: list(flat[at:at + n]) if n else flat[at] for name, at, n in self.fields}


_LAYOUTS = {msg_id: _Layout(mav.mavlink_map[msg_id]) for msg_id in HOT}


def decode_frame(frame: bytes) -> FastMessage | None:
    """The message of one complete unsigned MAVLink 2 frame of a :data:`HOT` type; None if it is
    not one, or its CRC is wrong (pymavlink then says why)."""
    if len(frame) < _HEADER_LEN + _CRC_LEN or frame[0] != _MAGIC_V2 or frame[2] != 0:
        return None
    length = frame[1]
    if len(frame) != _HEADER_LEN + length + _CRC_LEN:
        return None
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    layout = _LAYOUTS.get(msg_id)
    if layout is None:
        return None
    end = _HEADER_LEN + length
    if _crc16(frame[1:end] + layout.crc_extra).crc != _crc_unpack(frame, end)[0]:
        return None
    return FastMessage(layout.name, layout.values(frame[_HEADER_LEN:end]), frame, frame[4], frame[5], frame[6])


def send(link, msg_id: int, *args) -> None:
    """Send message ``msg_id`` (one of :data:`HOT`) on pymavlink ``link`` with the arguments of
    pymavlink's ``<name>_send`` method, in its order."""
    layout, m = _LAYOUTS[msg_id], link.mav
    if m.signing.sign_outgoing:
        getattr(m, layout.send_method)(*args)
        return
    payload = layout.payload(args)
    header = _pack_header(_MAGIC_V2, len(payload), 0, 0, m.seq, m.srcSystem, m.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
    body = header + payload
    buf = body + _pack_crc(_crc16(body[1:] + layout.crc_extra).crc)
    link.write(buf)
    m.seq = (m.seq + 1) % 256
    m.total_packets_sent += 1
    m.total_bytes_sent += len(buf)
    if m.send_callback is not None:
        m.send_callback(FastMessage(layout.name, layout.values(payload), buf, header[4], header[5], header[6]),
                        *m.send_callback_args, **m.send_callback_kwargs)


def _fast_readable(link) -> bool:
    return (isinstance(link, mavutil.mavudp) and link.mav.signing.secret_key is None and link.mav.buf_len() == 0)


def _parsed(link, data: bytes) -> Iterator:
    """pymavlink's messages of ``data``, as its ``recv_msg`` posts them."""
    msg = link.mav.parse_char(data)
    while msg is not None:
        link.post_message(msg)
        yield msg
        msg = link.mav.parse_char(b"")


def _datagram_messages(link, data: bytes) -> Iterator:
    i, n = 0, len(data)
    while i < n:
        if data[i] != _MAGIC_V2 or n - i < _HEADER_LEN + _CRC_LEN or data[i + 2] & ~1:
            break  # not the start of a MAVLink 2 frame (or one pymavlink refuses): the rest is its
        end = i + _HEADER_LEN + data[i + 1] + _CRC_LEN + (_SIGNATURE_LEN if data[i + 2] & 1 else 0)
        if end > n:
            break
        frame = data[i:end]
        msg = decode_frame(frame)
        if msg is None:
            yield from _parsed(link, frame)
        else:
            link.post_message(msg)
            yield msg
        i = end
    if i < n:
        yield from _parsed(link, data[i:])


def messages(link) -> Iterator:
    """Every message waiting on ``link`` (a pymavlink ``mavfile``), in order, without blocking;
    read lazily, so a message is handled before the next datagram is read. OSError and
    ValueError from the link pass through, as from ``recv_msg``."""
    while True:
        if not _fast_readable(link):
            msg = link.recv_msg()
            if msg is None:
                return
            yield msg
            continue
        data = link.recv()
        if not data:
            return
        if link.first_byte:
            link.auto_mavlink_version(data)
        yield from _datagram_messages(link, bytes(data))


_FAST_SEND = {"attitude_quaternion_send": mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "highres_imu_send": mav.MAVLINK_MSG_ID_HIGHRES_IMU,
              "camera_trigger_send": mav.MAVLINK_MSG_ID_CAMERA_TRIGGER}


def send_named(link, method: str, args: tuple) -> None:
    """pymavlink's ``link.mav.<method>(*args)``; the lockstep exchange's own messages
    (ATTITUDE_QUATERNION, HIGHRES_IMU, CAMERA_TRIGGER) through :func:`send` (the same bytes)."""
    msg_id = _FAST_SEND.get(method)
    if msg_id is None:
        getattr(link.mav, method)(*args)
    else:
        send(link, msg_id, *args)
