"""Connection URLs (mavlink_common/url.py): every form parses, every malformed one is refused
with the URL and the rule in the message."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink_common.url import MavlinkUrl, parse_mavlink_url


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("udpin://127.0.0.1:14540", MavlinkUrl("udpin", host="127.0.0.1", port=14540)),
        ("udpin://:14540", MavlinkUrl("udpin", host="0.0.0.0", port=14540)),
        ("UDPIN://localhost:14541", MavlinkUrl("udpin", host="localhost", port=14541)),
        ("udpout://127.0.0.1:14550", MavlinkUrl("udpout", host="127.0.0.1", port=14550)),
        ("tcp://127.0.0.1:5760", MavlinkUrl("tcp", host="127.0.0.1", port=5760)),
        ("tcpout://127.0.0.1:5760", MavlinkUrl("tcp", host="127.0.0.1", port=5760)),
        ("tcpin://:5760", MavlinkUrl("tcpin", host="0.0.0.0", port=5760)),
        ("udpin://[::1]:14540", MavlinkUrl("udpin", host="::1", port=14540)),
        ("serial:///dev/ttyACM0:921600", MavlinkUrl("serial", device="/dev/ttyACM0", baud=921600)),
        ("serial:///dev/pts/7", MavlinkUrl("serial", device="/dev/pts/7", baud=57600)),
    ],
)
def test_parses(text: str, want: MavlinkUrl) -> None:
    assert parse_mavlink_url(text) == want


@pytest.mark.parametrize(
    ("text", "rule"),
    [
        ("127.0.0.1:14540", "SCHEME://"),
        ("http://127.0.0.1:80", "unknown scheme 'http'"),
        ("udpin://127.0.0.1", "needs a port"),
        ("udpin://127.0.0.1:0", "1..65535"),
        ("udpin://127.0.0.1:70000", "1..65535"),
        ("udpin://127.0.0.1:port", "1..65535"),
        ("udpout://:14550", "needs a host"),
        ("tcp://:5760", "needs a host"),
        ("udpin://999.1.1.1:14540", "not an IPv4 address"),
        ("udpin://[zz]:14540", "not an IPv6 address"),
        ("udpin://127.0.0.1:14540/x", "no path"),
        ("serial://dev/ttyACM0", "absolute device path"),
        ("serial:///dev/ttyACM0:fast", "baud"),
        ("serial:///dev/ttyACM0:10", "baud"),
        ("serial:///dev/:57600", "not a device path"),
    ],
)
def test_refuses_with_rule(text: str, rule: str) -> None:
    with pytest.raises(ValueError) as err:
        parse_mavlink_url(text)
    assert repr(text) in str(err.value) and rule in str(err.value)


@given(st.text(max_size=40))
def test_any_text_parses_or_is_refused_cleanly(text: str) -> None:
    try:
        url = parse_mavlink_url(text)
    except ValueError as exc:
        assert "connection URL" in str(exc)
    else:  # what parses prints back to a URL that parses to the same thing
        assert parse_mavlink_url(str(url)) == url
