"""Hypothesis strategies for MAVLink input: well-formed packets of any common message with
hostile field values (NaN, inf, extremes), the same packets mutated (bit flips, cuts, splices),
signed-looking packets, and raw bytes."""

import math

from hypothesis import strategies as st

from ibvs_common.mavlink_io import mavutil

mav = mavutil.mavlink

_HOSTILE_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                            st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3.4e38, 1e-45]))
_MESSAGES = sorted((cls for cls in mav.mavlink_map.values()), key=lambda c: c.msgname)
_HOT = {"SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET",
        "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "HEARTBEAT", "HIGHRES_IMU", "ATTITUDE_QUATERNION", "CAMERA_TRIGGER",
        "COMMAND_ACK", "TIMESYNC", "REQUEST_DATA_STREAM", "SET_POSITION_TARGET_LOCAL_NED"}
_HOT_MESSAGES = [c for c in _MESSAGES if c.msgname in _HOT]


class _Wire:
    def __init__(self):
        self.data = b""

    def write(self, data):
        self.data += data


def _field_value(kind: str, length: int, draw):
    base = kind.split("[")[0]
    if base in ("float", "double"):
        one = lambda: draw(_HOSTILE_FLOATS)  # noqa: E731
    elif base == "char":
        return draw(st.binary(max_size=length or 1))
    else:
        bits = {"int8_t": 8, "uint8_t": 8, "int16_t": 16, "uint16_t": 16, "int32_t": 32, "uint32_t": 32,
                "int64_t": 64, "uint64_t": 64, "uint8_t_mavlink_version": 8}.get(base, 8)
        signed = base.startswith("int")
        low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        one = lambda: draw(st.one_of(st.integers(low, high), st.sampled_from([low, high, 0, 1])))  # noqa: E731
    return [one() for _ in range(length)] if length else one()


@st.composite
def packet(draw, system=st.integers(0, 255), component=st.integers(0, 255), hot=True) -> bytes:
    """One well-formed MAVLink 2 packet of a random message with random (often hostile) fields."""
    cls = draw(st.sampled_from(_HOT_MESSAGES if hot and draw(st.booleans()) else _MESSAGES))
    encoder = mav.MAVLink(_Wire(), srcSystem=draw(system), srcComponent=draw(component))
    length_of = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array lengths are in wire order
    values = [_field_value(t, length_of[name], draw) for name, t in zip(cls.fieldnames, cls.fieldtypes)]
    if cls.msgname in _HOT and "target_system" in cls.fieldnames and draw(st.booleans()):
        values[cls.fieldnames.index("target_system")] = 1
    try:
        msg = cls(*values)
        encoder.send(msg)
    except Exception:  # a value pymavlink cannot pack (e.g. a NaN in an int): send a heartbeat instead
        encoder.heartbeat_send(6, 8, 0, 0, 0)
    return encoder.file.data


@st.composite
def mutated(draw, source=None) -> bytes:
    """A packet with bit flips, a cut, or a spliced tail."""
    data = bytearray(draw(source if source is not None else packet()))
    how = draw(st.sampled_from(["flip", "cut", "splice", "sign"]))
    if how == "flip" and data:
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
    elif how == "cut":
        data = data[: draw(st.integers(0, len(data)))]
    elif how == "splice":
        data += draw(st.binary(max_size=64))
    elif how == "sign" and len(data) > 2:
        data[2] |= 1  # the signed flag, with no (or a garbage) signature block
        data += draw(st.binary(min_size=0, max_size=13))
    return bytes(data)


def mavlink_bytes():
    """Anything a UDP peer could send: packets, mutated packets, several in one datagram, or junk."""
    one = st.one_of(packet(), mutated(), st.binary(max_size=300))
    return st.lists(one, min_size=1, max_size=4).map(b"".join)
