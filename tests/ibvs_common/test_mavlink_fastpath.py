"""The lockstep fast path against pymavlink itself: every hot message packed to the same bytes,
decoded to the same fields, and a datagram of hot, other, signed, damaged and MAVLink 1 packets
read over real UDP in the same order with the same content as pymavlink's ``recv_msg`` reads it."""

import socket
import struct
import time

import numpy as np
import pytest

from ibvs_common import mavlink_fastpath
from ibvs_common.mavlink_io import mavutil, open_link

mav = mavutil.mavlink
_INT_RANGES = {"uint8_t": (0, 255), "uint16_t": (0, 65535), "uint32_t": (0, 2**32 - 1), "uint64_t": (0, 2**64 - 1),
               "int8_t": (-128, 127), "int16_t": (-32768, 32767), "int32_t": (-2**31, 2**31 - 1)}


def _random_args(cls, rng, zero_share=0.3):
    """Arguments of ``cls``'s send method: random values its wire types hold exactly, some zero
    (so MAVLink 2's trailing-zero cut is exercised)."""
    args = []
    for name, kind, n in zip(cls.fieldnames, cls.fieldtypes, [cls.array_lengths[o] for o in cls.orders]):
        def one():
            if rng.random() < zero_share:
                return 0
            if kind == "float":
                return float(np.float32(rng.normal(0.0, 100.0)))
            lo, hi = _INT_RANGES[kind]
            return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if kind == "uint64_t" else np.int64))
        args.append([one() for _ in range(n)] if n else one())
    return args


class _Capture:
    def __init__(self):
        self.written = []

    def write(self, buf):
        self.written.append(bytes(buf))


def _pymavlink(system=1, component=1):
    m = mav.MAVLink(_Capture(), srcSystem=system, srcComponent=component)
    m.robust_parsing = True
    return m


class _FastLink:
    """What :func:`mavlink_fastpath.send` needs of a pymavlink link: ``mav`` and ``write``."""

    def __init__(self, system=1, component=1):
        self.mav = _pymavlink(system, component)
        self.written = []

    def write(self, buf):
        self.written.append(bytes(buf))


@pytest.mark.parametrize("msg_id", mavlink_fastpath.HOT)
def test_send_packs_the_bytes_pymavlink_packs(msg_id):
    cls = mav.mavlink_map[msg_id]
    rng = np.random.default_rng(msg_id)
    theirs, ours = _pymavlink(7, 191), _FastLink(7, 191)
    sent_callback = []
    ours.mav.set_send_callback(sent_callback.append)
    cases = [_random_args(cls, rng) for _ in range(200)] + [_random_args(cls, rng, zero_share=1.0)]
    for args in cases:
        getattr(theirs, cls.msgname.lower() + "_send")(*args)
        mavlink_fastpath.send(ours, msg_id, *args)
    assert ours.written == theirs.file.written  # every byte, sequence numbers 0..200 included
    assert ours.mav.seq == theirs.seq
    assert len(ours.written[-1]) == 10 + 1 + 2  # an all-zero payload is cut to one byte
    assert [m.get_msgbuf() for m in sent_callback] == ours.written


@pytest.mark.parametrize("msg_id", mavlink_fastpath.HOT)
def test_decode_gives_the_fields_pymavlink_decodes(msg_id):
    cls = mav.mavlink_map[msg_id]
    rng = np.random.default_rng(1000 + msg_id)
    packer, parser = _pymavlink(3, 1), _pymavlink()
    for args in [_random_args(cls, rng) for _ in range(200)] + [_random_args(cls, rng, zero_share=1.0)]:
        getattr(packer, cls.msgname.lower() + "_send")(*args)
        frame = packer.file.written[-1]
        theirs = parser.parse_char(frame)
        ours = mavlink_fastpath.decode_frame(frame)
        assert ours.get_type() == theirs.get_type()
        assert ours.to_dict() == theirs.to_dict()
        assert (ours.get_srcSystem(), ours.get_srcComponent(), ours.get_seq()) == (3, 1, theirs.get_seq())
        assert ours.get_msgbuf() == bytes(theirs.get_msgbuf())


def test_decode_refuses_what_it_does_not_check():
    packer = _pymavlink()
    packer.highres_imu_send(1, 0.1, 0.2, 9.8, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0, 63)
    frame = packer.file.written[-1]
    assert mavlink_fastpath.decode_frame(frame) is not None
    damaged = frame[:-1] + bytes([frame[-1] ^ 1])
    assert mavlink_fastpath.decode_frame(damaged) is None  # bad CRC: pymavlink's BAD_DATA says why
    assert mavlink_fastpath.decode_frame(frame[:-1]) is None
    packer.heartbeat_send(2, 12, 0, 0, 3)
    assert mavlink_fastpath.decode_frame(packer.file.written[-1]) is None  # not a hot message


def _mixed_datagrams():
    """Datagrams as a flight controller and a hostile network make them."""
    fc, other = _pymavlink(1, 1), _pymavlink(42, 7)
    signer = _pymavlink(1, 1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id, signer.signing.timestamp, signer.signing.sign_outgoing = 0, 1, True
    v1 = mavutil.mavlink.MAVLink(_Capture(), srcSystem=1, srcComponent=1)
    datagrams = []

    def take(*links):
        out = b"".join(b for link in links for b in link.file.written)
        for link in links:
            link.file.written.clear()
        return out

    for k in range(50):
        fc.camera_trigger_send(k * 33_000, k)
        fc.attitude_quaternion_send(k, 1.0, 0.0, 0.0, 0.0, 0.1 * k, -0.2, 0.3)
        fc.highres_imu_send(k * 1000, 0.1, 0.2, -9.8, 0.01 * k, 0.02, 0.03, 0, 0, 0, 1013.25, 0, 0, 20.0, 63)
        datagrams.append(take(fc))
    fc.heartbeat_send(2, 12, 0, 0, 3)  # a non-hot packet first, then hot ones
    fc.attitude_quaternion_send(1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    datagrams.append(take(fc))
    other.set_attitude_target_send(5, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.5)
    good = take(other)
    datagrams.append(good[:-1] + bytes([good[-1] ^ 0xFF]) + good)  # a damaged hot packet, then a good one
    signer.highres_imu_send(7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    fc.highres_imu_send(8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    datagrams.append(take(signer, fc))  # signed (not verified here), then unsigned
    fc.highres_imu_send(9, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    datagrams.append(b"\x00\x13garbage" + take(fc))
    v1.highres_imu_send(10, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    datagrams.append(take(v1))
    fc.highres_imu_send(11, 0.5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    whole = take(fc)
    datagrams += [whole + whole[:7], whole[7:]]  # a packet split across two datagrams
    return datagrams


def _summary(msg):
    kind = msg.get_type()
    if kind == "BAD_DATA":
        return kind, bytes(msg.data)
    return kind, msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(), bytes(msg.get_msgbuf()), msg.to_dict()


def _read_all(read, timeout_s=2.0, expected=None):
    out, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline and (expected is None or len(out) < expected):
        out += [_summary(m) for m in read()]
        time.sleep(0.002)
    return out


def test_a_udp_link_yields_what_pymavlink_recv_msg_yields():
    """Two real ``udpin`` links, one read through the fast path and one by ``recv_msg``, are sent
    the same datagrams; they must read the same messages, BAD_DATA included, in the same order."""
    ports = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        ports.append(s.getsockname()[1])
        s.close()
    fast, plain = (open_link(f"udpin:127.0.0.1:{p}", 245, 190) for p in ports)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for datagram in _mixed_datagrams():
            for port in ports:
                sender.sendto(datagram, ("127.0.0.1", port))
            time.sleep(0.001)

        def recv_msg_loop():
            msgs = []
            while (m := plain.recv_msg()) is not None:
                msgs.append(m)
            return msgs

        theirs = _read_all(recv_msg_loop)
        ours = _read_all(lambda: list(mavlink_fastpath.messages(fast)), expected=len(theirs))
    finally:
        sender.close()
        fast.close()
        plain.close()
    assert len(theirs) > 160
    assert sum(kind == "BAD_DATA" for kind, *_ in theirs) >= 2
    assert ours == theirs
    assert fast.clients == plain.clients  # the sender was admitted as a peer by both


def test_a_signing_link_is_read_by_pymavlink():
    link = open_link("udpin:127.0.0.1:0", 245, 190)
    try:
        link.mav.signing.secret_key = bytes(32)
        assert not mavlink_fastpath._fast_readable(link)
    finally:
        link.close()


def test_header_layout_is_mavlink_2():
    packer = _pymavlink(9, 8)
    packer.camera_trigger_send(123, 4)
    frame = packer.file.written[-1]
    magic, length, incompat, compat, seq, system, component, id_low, id_high = struct.unpack_from("<BBBBBBBHB", frame)
    assert (magic, incompat, system, component, id_low | id_high << 16) == (0xFD, 0, 9, 8, mav.MAVLINK_MSG_ID_CAMERA_TRIGGER)
    assert len(frame) == 10 + length + 2
