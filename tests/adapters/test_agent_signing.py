"""The agent side of MAVLink 2 signing: key files (mavlink_common.signing_keys), the config field,
and MavlinkVehicleLink with a key against a signed simulated vehicle (in-process, real UDP on
127.0.0.1, random free ports; the runner thread is always stopped)."""

from __future__ import annotations

import contextlib
import random
import socket
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from mavformation.adapters.mavlink.link import LinkError, MavlinkLinkConfig, MavlinkVehicleLink
from mavformation.agent.ports import AttitudeThrustSetpoint
from mavlink_common.geo import GeoPoint
from mavlink_common.geo import GeoPoint as SimGeoPoint
from mavlink_common.signing_keys import SigningKeyError, generate_key_file, load_key
from sim_vehicles.runner import Runner
from sim_vehicles.vehicle import SimVehicle
from sim_vehicles.vehicle_config import VehicleConfig

KEY = bytes(range(100, 132))
WORLD = GeoPoint(47.397742, 8.545594, 488.0)
HEADING_NORTH = np.pi / 2
Q_NORTH = np.array([np.cos(HEADING_NORTH / 2), 0.0, 0.0, np.sin(HEADING_NORTH / 2)])


# ---------------------------------------------------------------------------- key files
def test_generate_and_load_key_files(tmp_path: Path) -> None:
    p = tmp_path / "run.key"
    key = generate_key_file(p)
    assert len(key) == 32 and stat.S_IMODE(p.stat().st_mode) == 0o600
    assert p.read_text().strip() == key.hex() and load_key(p) == key
    with pytest.raises(SigningKeyError, match="already exists"):
        generate_key_file(p)
    assert generate_key_file(p, overwrite=True) != key
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_key(raw) == KEY


@pytest.mark.parametrize(
    ("content", "mode", "match"),
    [
        (b"abcd\n", 0o600, "64 hex digits or 32 raw bytes"),
        (b"zz" * 32, 0o600, "64 hex digits or 32 raw bytes"),
        (KEY.hex().encode(), 0o640, "chmod 600"),
    ],
)
def test_bad_key_files_are_explained(tmp_path: Path, content: bytes, mode: int, match: str) -> None:
    p = tmp_path / "k"
    p.write_bytes(content)
    p.chmod(mode)
    with pytest.raises(SigningKeyError, match=match) as info:
        load_key(p)
    assert KEY.hex() not in str(info.value)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_key(tmp_path / "missing")


def test_config_signing_key_is_checked_and_not_printed() -> None:
    cfg = MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, signing_key=KEY)
    assert KEY.hex() not in repr(cfg) and str(KEY) not in repr(cfg)
    with pytest.raises(ValueError, match="signing_key"):
        MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, signing_key=b"short")


# ---------------------------------------------------------------------------- flight
def _free_block(n: int = 3) -> int:
    for _ in range(200):
        base = random.randrange(30000, 60000, 10)
        socks = []
        try:
            for off in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + off))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port block")


@contextlib.contextmanager
def vehicle(base: int, key: bytes | None) -> Iterator[SimVehicle]:
    cfg = VehicleConfig(
        sysid=1,
        start_world_ned_m=(0.0, 0.0, -2.0),
        world_ref=SimGeoPoint(WORLD.lat_deg, WORLD.lon_deg, WORLD.alt_m),
        api_local=("127.0.0.1", base + 1),
        api_remote=("127.0.0.1", base),
        gcs_local=("127.0.0.1", base + 2),
        gcs_remote=("127.0.0.1", base + 3),
        in_air=True,
        common_origin=True,
        signing_key=key,
    )
    v = SimVehicle(cfg, time.monotonic())
    runner = Runner([v], False, cfg.step_s)
    thread = threading.Thread(target=runner.run, name="sim-vehicles", daemon=True)
    thread.start()
    try:
        yield v
    finally:
        runner.stop()
        thread.join(timeout=5.0)
        runner.close()
        assert not thread.is_alive()


@contextlib.contextmanager
def agent_link(base: int, key: bytes | None) -> Iterator[MavlinkVehicleLink]:
    cfg = MavlinkLinkConfig(mass_kg=1.0, world_ref=WORLD, listen_port=base, signing_key=key)
    link = MavlinkVehicleLink(cfg)
    try:
        yield link
    finally:
        link.close()


def test_signed_agent_link_takes_offboard_and_hovers() -> None:
    base = _free_block(4)
    with vehicle(base, KEY) as v, agent_link(base, KEY) as link:
        link.connect(timeout_s=10.0)
        own = link.wait_state(1.0)
        assert own is not None
        p0 = own.pos_enu_m.copy()
        hover = AttitudeThrustSetpoint(own.t_s, 9.81, Q_NORTH, own.seq)
        link.start_offboard(hover)
        link.arm(hover)
        st = link.status()
        assert st.armed and (st.custom_mode >> 16) & 0xFF == 6  # OFFBOARD
        n, dev = 0, 0.0
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            own = link.wait_state(0.5)
            if own is not None:
                n += 1
                dev = max(dev, float(np.linalg.norm(own.pos_enu_m - p0)))
                link.send_setpoint(AttitudeThrustSetpoint(own.t_s, 9.81, Q_NORTH, own.seq))
        print(f"signed hover: {n} states, max deviation {dev * 100:.2f} cm")
        assert n > 50 and dev < 0.1
        assert v.autopilot.mode.name == "OFFBOARD"
        assert not [k for k in v.counters.counts if k.startswith("signing_")], v.counters.counts
        assert not [k for k in link.counters() if k.startswith("signing_")], link.counters()


def test_keyed_agent_ignores_an_unsigned_vehicle() -> None:
    base = _free_block(4)
    with vehicle(base, None), agent_link(base, KEY) as link:
        with pytest.raises(LinkError):
            link.connect(timeout_s=2.0)
        c = link.counters()
        assert c.get("signing_unsigned", 0) > 10, c


def test_agent_without_the_key_cannot_fly_a_signed_vehicle() -> None:
    base = _free_block(4)
    with vehicle(base, KEY) as v, agent_link(base, None) as link:
        with contextlib.suppress(LinkError):  # connects read-only at best; commands are denied
            link.connect(timeout_s=3.0)
        assert v.counters.counts.get("signing_unsigned", 0) > 0
        assert not v.autopilot.mode.name == "OFFBOARD"
