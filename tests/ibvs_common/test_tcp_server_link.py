"""The listening TCP link against real TCP connections on loopback: several clients served, silent
ones dropped, two clients' bytes never mixed in one frame, a signed link admits only signers."""

import select
import socket
import threading
import time

import pytest

from ibvs_common.mavlink_io import mavutil, open_link
from ibvs_common.tcp_server_link import MAX_TCP_CLIENTS, TCP_HELLO_S, TcpServerLink
from tests.processes import free_tcp_port

mav = mavutil.mavlink


@pytest.fixture
def server():
    port = free_tcp_port()
    link = open_link(f"tcpin:127.0.0.1:{port}", 1, 1)
    link.test_port = port
    yield link
    link.close()


def _client(port: int, system: int):
    return open_link(f"tcp:127.0.0.1:{port}", system, 190)


def _heard(server, timeout_s: float) -> dict[int, int]:
    """HEARTBEATs the server parses within ``timeout_s``, counted by source system."""
    seen: dict[int, int] = {}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = server.recv_match(blocking=True, timeout=0.05)
        if msg is not None and msg.get_type() == "HEARTBEAT":
            seen[msg.get_srcSystem()] = seen.get(msg.get_srcSystem(), 0) + 1
    return seen


def test_tcpin_is_served_by_the_several_client_link(server):
    assert isinstance(server, TcpServerLink)


def test_a_silent_connection_does_not_keep_a_real_client_out_and_is_dropped(server):
    squatter = socket.create_connection(("127.0.0.1", server.test_port))
    client = _client(server.test_port, 7)
    try:
        client.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert _heard(server, 1.0).get(7) == 1
        server.mav.heartbeat_send(2, 12, 0, 0, 0)
        assert client.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0) is not None
        deadline = time.monotonic() + TCP_HELLO_S + 3.0
        while time.monotonic() < deadline and server.dropped.total() == 0:
            server.recv_msg()
            time.sleep(0.05)
        assert server.dropped.counts == {f"no_MAVLink_within_{TCP_HELLO_S:g}_s_of_connecting": 1}
        squatter.settimeout(2.0)
        while squatter.recv(4096):  # what it was sent, then the end: the server closed it
            pass
        assert len(server.clients) == 1  # the real client stays
    finally:
        squatter.close()
        client.close()


def test_two_clients_bytes_never_mix_in_one_frame(server):
    # each client's heartbeat arrives split across writes; interleaving them at the byte level
    # would corrupt both frames in one shared parser
    a, b = socket.create_connection(("127.0.0.1", server.test_port)), socket.create_connection(("127.0.0.1", server.test_port))
    frames, seen = {}, {3: 0, 4: 0}
    for system in (3, 4):
        encoder = mavutil.mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
        frames[system] = encoder.heartbeat_encode(6, 8, 0, 0, 0).pack(encoder)
    try:
        for _ in range(20):
            for sock, system in ((a, 3), (b, 4)):
                sock.sendall(frames[system][:5])
            time.sleep(0.002)
            msg = server.recv_msg()  # reads whatever half-frames are there
            assert msg is None or msg.get_type() != "BAD_DATA"
            if msg is not None:
                seen[msg.get_srcSystem()] += 1
            for sock, system in ((a, 3), (b, 4)):
                sock.sendall(frames[system][5:])
        for system, n in _heard(server, 1.0).items():
            seen[system] += n
        assert seen == {3: 20, 4: 20}
        assert not server.dropped.counts
    finally:
        a.close()
        b.close()


def test_200_held_connections_cost_a_real_client_at_most_the_hello_time(server):
    heard: dict[int, float] = {}
    stop = threading.Event()

    def serve():  # the server's loop, as the plant's and the companion's run it
        while not stop.is_set():
            select.select([server.fd], [], [], 0.05)
            msg = server.recv_msg()
            while msg is not None:
                if msg.get_type() == "HEARTBEAT":
                    heard.setdefault(msg.get_srcSystem(), time.monotonic())
                msg = server.recv_msg()

    pump = threading.Thread(target=serve, daemon=True)
    pump.start()
    holders = []
    try:
        for _ in range(200):
            s = socket.socket()
            s.setblocking(False)
            s.connect_ex(("127.0.0.1", server.test_port))
            holders.append(s)
        start = time.monotonic()
        client = _client(server.test_port, 9)
        while time.monotonic() - start < TCP_HELLO_S + 10.0 and 9 not in heard:
            client.mav.heartbeat_send(6, 8, 0, 0, 0)
            time.sleep(0.1)
        assert 9 in heard, f"dropped {server.dropped.counts}"
        assert heard[9] - start < TCP_HELLO_S + 2.0
        assert len(server.clients) <= MAX_TCP_CLIENTS
        client.close()
    finally:
        stop.set()
        pump.join()
        for s in holders:
            s.close()


def test_a_signed_link_keeps_only_clients_that_sign(tmp_path):
    from ibvs_common.signing import Signing

    key = bytes(range(32))
    port = free_tcp_port()
    signing = Signing(key, tmp_path / "signing.json")
    server = open_link(f"tcpin:127.0.0.1:{port}", 1, 1, signing=signing)
    unsigned, signed = _client(port, 5), _client(port, 6)
    signed.setup_signing(key, sign_outgoing=True)
    try:
        deadline = time.monotonic() + TCP_HELLO_S + 3.0
        seen: dict[int, int] = {}
        while time.monotonic() < deadline:
            unsigned.mav.heartbeat_send(6, 8, 0, 0, 0)
            signed.mav.heartbeat_send(6, 8, 0, 0, 0)
            for system, n in _heard(server, 0.2).items():
                seen[system] = seen.get(system, 0) + n
        assert set(seen) == {6}
        # the unsigned client was dropped (pymavlink's tcp: client reconnects, and is dropped again)
        assert server.dropped.counts[f"no_MAVLink_within_{TCP_HELLO_S:g}_s_of_connecting"] >= 1
        assert sum(c.spoke_s is not None for c in server.clients.values()) == 1
    finally:
        unsigned.close()
        signed.close()
        server.close()
