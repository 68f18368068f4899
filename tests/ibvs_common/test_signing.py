"""MAVLink 2 signing (ibvs_common.signing) against pymavlink's own signer: forged, replayed, unsigned.

The packets are made by pymavlink's MAVLink encoder with its own signing (a signer that shares no
code with ibvs_common.signing); they are fed to a receiving pymavlink parser whose verification is
ibvs_common.signing's, exactly as a link of either process receives them.
"""

import os

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common  # noqa: E402

from ibvs_common.signing import EPOCH_2015_S, NEW_STREAM_WINDOW_TICKS, TICKS_PER_S, Signing  # noqa: E402

KEY = bytes(range(32))


class _Wire:
    """Bytes a pymavlink encoder wrote (no socket: the parser reads them as a link's recv would)."""

    def __init__(self):
        self.buf = b""

    def write(self, data):
        self.buf += data


def signer(key=KEY, system=250, link_id=0, timestamp=None):
    """pymavlink's own MAVLink encoder, signing with its own code."""
    mav = common.MAVLink(_Wire(), srcSystem=system, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp if timestamp is not None else int((1.9e9 - EPOCH_2015_S) * TICKS_PER_S)
    return mav


def packet(mav, send=lambda m: m.heartbeat_send(6, 8, 0, 0, 0)) -> bytes:
    mav.file.buf = b""
    send(mav)
    return mav.file.buf


class _Link:
    """What Signing.attach needs of a pymavlink mavfile: ``.mav``."""

    def __init__(self):
        self.mav = common.MAVLink(_Wire(), srcSystem=1, srcComponent=1)


def receiver(signing: Signing) -> common.MAVLink:
    link = _Link()
    signing.attach(link)
    return link.mav


def parse(mav: common.MAVLink, data: bytes):
    mav.robust_parsing = True  # as pymavlink's links set it: a bad packet becomes BAD_DATA
    msgs = mav.parse_buffer(data) or []
    assert len(msgs) == 1
    return msgs[0]


def _ok(msg) -> bool:
    return msg.get_type() != "BAD_DATA"


def forged_packet() -> bytes:
    """Signed flag, valid CRC, a garbage signature (another key) and timestamp 2^48-1."""
    return packet(signer(key=os.urandom(32), timestamp=(1 << 48) - 1))


def test_pymavlinks_own_check_is_locked_by_one_forged_packet():
    # the defect the project's verifier exists for: pymavlink 2.4 stores the timestamp first
    victim = common.MAVLink(_Wire(), srcSystem=1, srcComponent=1)
    victim.signing.secret_key, victim.signing.timestamp = KEY, 0
    genuine = signer()
    assert _ok(parse(victim, packet(genuine)))
    parse(victim, forged_packet())
    assert not _ok(parse(victim, packet(genuine)))  # every genuine packet after it is "old"


def test_a_forged_packet_changes_nothing_and_genuine_traffic_goes_on():
    signing = Signing(KEY, clock=lambda: 1.9e9)
    mav, genuine = receiver(signing), signer()
    assert _ok(parse(mav, packet(genuine)))
    before = dict(signing.streams), signing.timestamp
    forged = parse(mav, forged_packet())
    assert not _ok(forged) and "bad signature" in forged.reason
    assert (dict(signing.streams), signing.timestamp) == before
    assert all(_ok(parse(mav, packet(genuine))) for _ in range(10))
    assert signing.refused == {"bad signature": 1} and signing.accepted == 11


def test_a_replayed_packet_is_refused_on_its_own_link_and_on_every_other_link_of_the_process():
    signing = Signing(KEY, clock=lambda: 1.9e9)
    onboard, ground = receiver(signing), receiver(signing)
    captured = packet(signer(), lambda m: m.command_long_send(1, 1, common.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert _ok(parse(onboard, captured))
    assert "replayed" in parse(onboard, captured).reason
    assert "replayed" in parse(ground, captured).reason


def test_a_restarted_process_refuses_a_replayed_arm_and_its_own_timestamps_never_go_back(tmp_path):
    state = tmp_path / "signing.json"
    first = Signing(KEY, state, clock=lambda: 1.9e9)
    mav = receiver(first)
    arm = packet(signer(), lambda m: m.command_long_send(1, 1, common.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert _ok(parse(mav, arm))  # a command: written at once, no close needed (as after SIGKILL)
    for _ in range(1000):
        mav.heartbeat_send(6, 8, 0, 0, 0)
    sent_last = first.timestamp
    again = Signing(KEY, state, clock=lambda: 1.9e9 - 3600)  # even with the wall clock an hour back
    assert "replayed" in parse(receiver(again), arm).reason
    assert again.timestamp > sent_last


def test_unsigned_input_is_refused_unless_its_message_is_listed():
    unsigned = common.MAVLink(_Wire(), srcSystem=250, srcComponent=190)
    strict = receiver(Signing(KEY, clock=lambda: 1.9e9))
    assert "unsigned" in parse(strict, packet(unsigned)).reason
    relaxed = receiver(Signing(KEY, unsigned=("HEARTBEAT",), clock=lambda: 1.9e9))
    assert _ok(parse(relaxed, packet(unsigned)))
    assert not _ok(parse(relaxed, packet(unsigned, lambda m: m.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))))


def test_a_new_stream_more_than_a_minute_old_is_refused_and_a_newer_one_accepted():
    signing = Signing(KEY, clock=lambda: 1.9e9)
    now = signing.timestamp
    mav = receiver(signing)
    assert "60 s" in parse(mav, packet(signer(system=10, timestamp=now - NEW_STREAM_WINDOW_TICKS - 1))).reason
    assert _ok(parse(mav, packet(signer(system=11, timestamp=now - NEW_STREAM_WINDOW_TICKS + 100))))


def test_what_we_sign_pymavlinks_verifier_accepts():
    signing = Signing(KEY, clock=lambda: 1.9e9)
    ours = receiver(signing)
    ours.file.buf = b""
    ours.heartbeat_send(6, 8, 0, 0, 0)
    theirs = common.MAVLink(_Wire(), srcSystem=250, srcComponent=190)
    theirs.signing.secret_key, theirs.signing.timestamp = KEY, 0
    assert _ok(parse(theirs, ours.file.buf)) and theirs.signing.goodsig_count == 1


def test_a_corrupt_state_file_is_an_error_naming_it(tmp_path):
    state = tmp_path / "signing.json"
    state.write_text("{not json")
    with pytest.raises(ValueError, match="signing.json"):
        Signing(KEY, state)


def test_after_a_restart_a_new_peer_is_accepted_though_our_own_timestamp_was_leased_ahead(tmp_path):
    state = tmp_path / "signing.json"
    first = Signing(KEY, state, clock=lambda: 1.9e9)
    assert _ok(parse(receiver(first), packet(signer(system=20))))
    again = Signing(KEY, state, clock=lambda: 1.9e9 + 1)  # its send timestamp now ~100 s ahead
    newcomer = signer(system=21, timestamp=int((1.9e9 + 1 - EPOCH_2015_S) * TICKS_PER_S))
    assert _ok(parse(receiver(again), packet(newcomer)))


def _wall(t):
    return int((t - EPOCH_2015_S) * TICKS_PER_S)


def test_a_ground_station_restarted_from_the_wall_clock_is_not_locked_out_by_a_plant_restarted_three_times(tmp_path):
    # peers adopt our send timestamp (pymavlink does); with it leased 100 s ahead per restart, a
    # QGroundControl or MAVProxy restarted with the same ids was a "replay" for minutes
    state, t = tmp_path / "signing.json", 1.9e9
    gcs = signer(system=255, timestamp=_wall(t))
    for restart in range(4):
        plant = Signing(KEY, state, clock=lambda now=t + restart: now)
        ours = receiver(plant)
        ours.file.buf = b""
        ours.heartbeat_send(2, 12, 0, 0, 4)
        gcs.parse_buffer(ours.file.buf)  # the ground station hears the plant: adopts its timestamp if newer
        gcs.signing.timestamp = max(gcs.signing.timestamp, int.from_bytes(ours.file.buf[-12:-6], "little"))
        arm = packet(gcs, lambda m: m.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        assert _ok(parse(ours, arm)), restart
        plant.save()
    fresh = signer(system=255, timestamp=_wall(t + 10))  # the ground station restarted, 10 s on, from the wall clock
    plant = Signing(KEY, state, clock=lambda: t + 10)
    assert _ok(parse(receiver(plant), packet(fresh)))
    assert plant.timestamp - _wall(t + 10) <= 3 * TICKS_PER_S  # never far ahead of the wall clock


def test_a_state_file_whose_timestamp_would_wrap_is_refused_at_load_not_resaved(tmp_path):
    import json

    state = tmp_path / "signing.json"
    state.write_text(json.dumps({"timestamp": (1 << 48) - 5, "streams": []}))
    with pytest.raises(ValueError, match="signing.json.*wrap"):
        Signing(KEY, state)
    assert json.loads(state.read_text())["timestamp"] == (1 << 48) - 5


def test_key_files_a_fifo_is_refused_unopened_a_raw_key_works_a_readable_one_is_warned_about(tmp_path, caplog):
    from ibvs_common.mavlink_io import load_signing_key

    fifo = tmp_path / "key.fifo"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="key.fifo is not a regular file"):
        load_signing_key(fifo)  # opening it would wait for a writer for ever
    with pytest.raises(ValueError, match="not a regular file"):
        load_signing_key(tmp_path)
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_signing_key(raw) == KEY and "signing_key_readable" not in caplog.text
    raw.chmod(0o644)
    assert load_signing_key(raw) == KEY and "signing_key_readable" in caplog.text
    garbage = tmp_path / "garbage.key"
    garbage.write_bytes(bytes(range(200, 256)) * 3)
    with pytest.raises(ValueError, match="garbage.key is neither"):
        load_signing_key(garbage)
