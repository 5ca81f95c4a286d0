"""Byte links on real loopback sockets and a real pseudo-terminal: bytes both ways, frames that
span stream chunks, and a peer that goes away (TCP closed, serial device gone) reported, not
raised."""

from __future__ import annotations

import os
import pty
import socket
import threading
import tty

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavlink_common.framing import FrameParser
from mavlink_common.links import open_link
from mavlink_common.url import MavlinkUrl


def _hb(seq: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, 1, 1)
    mav.seq = seq
    return mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)


def _drain(link, want: int, timeout_s: float = 5.0) -> bytes:
    got = b""
    while len(got) < want and link.wait_readable(timeout_s):
        got += b"".join(d for d, _ in link.read())
    return got


def test_udpin_answers_its_sender() -> None:
    link = open_link(MavlinkUrl("udpin", host="127.0.0.1", port=0))  # an ephemeral port
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5.0)
    try:
        assert link.peer is None and link.write(b"x") == "send_no_peer"
        peer.sendto(_hb(), link.local)
        assert link.wait_readable(5.0)
        [(data, addr)] = link.read()
        assert data == _hb() and addr == peer.getsockname()
        link.set_peer(addr)
        assert link.write(b"answer") == ""
        assert peer.recv(100) == b"answer"
    finally:
        link.close()
        peer.close()


def test_tcp_client_frames_across_chunks_and_server_close() -> None:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    link = open_link(f"tcp://127.0.0.1:{port}")
    conn, _ = srv.accept()
    parser = FrameParser(245, 191, datagram=link.datagram)
    try:
        frames = _hb(1) + _hb(2)
        conn.sendall(frames[:7])  # a frame cut in the middle: the parser must keep it
        first = _drain(link, 7)
        msgs, bad = parser.parse(first)
        assert msgs == [] and bad == []
        conn.sendall(frames[7:])
        msgs, bad = parser.parse(_drain(link, len(frames) - 7))
        assert [m.get_seq() for m in msgs] == [1, 2] and bad == []
        assert link.write(b"up") == "" and conn.recv(10) == b"up"
        conn.close()
        assert link.wait_readable(5.0)
        link.read()
        assert link.closed and "closed" in link.error
        assert link.write(b"x") == "send_no_peer"
    finally:
        link.close()
        srv.close()


def test_tcp_connect_refused_is_a_clear_error() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(OSError, match=f"cannot connect to TCP 127.0.0.1:{port}"):
        open_link(f"tcp://127.0.0.1:{port}", connect_timeout_s=0.3)


def test_tcpin_takes_the_next_client_after_one_leaves() -> None:
    link = open_link(MavlinkUrl("tcpin", host="127.0.0.1", port=0))
    port = link._server.getsockname()[1]  # noqa: SLF001 (the ephemeral port the test asked for)
    try:
        for payload in (b"first", b"second"):
            c = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            c.sendall(payload)
            assert _drain(link, len(payload)) == payload
            assert link.write(b"ok") == "" and c.recv(10) == b"ok"
            c.close()
            assert link.wait_readable(5.0)
            link.read()  # sees the close; a server stays open for the next client
            assert not link.closed and link.peer is None
    finally:
        link.close()


def test_serial_over_a_pty_and_the_device_vanishing() -> None:
    pytest.importorskip("serial")
    master, slave = pty.openpty()
    tty.setraw(master)
    link = open_link(f"serial://{os.ttyname(slave)}:115200")
    try:
        os.write(master, _hb(3))
        data = _drain(link, len(_hb(3)))
        msgs, bad = FrameParser(245, 191, datagram=False).parse(data)
        assert [m.get_seq() for m in msgs] == [3] and bad == []
        assert link.write(b"cmd") == ""
        got = b""
        while len(got) < 3:
            got += os.read(master, 10)
        assert got == b"cmd"
        os.close(slave)
        os.close(master)  # the device is gone (cable pulled)
        done = threading.Event()

        def poll() -> None:
            while not link.closed:
                if link.wait_readable(0.2):
                    link.read()
                else:
                    link.write(b"x")
            done.set()

        threading.Thread(target=poll, daemon=True).start()
        assert done.wait(5.0), "a vanished serial device was not noticed"
        assert "lost" in link.error
    finally:
        link.close()
