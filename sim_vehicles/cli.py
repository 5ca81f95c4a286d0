"""`sim-vehicles`: run N simulated MAVLink multirotors (PX4 multi-vehicle SITL port layout).

Instance i (system id base+i, component 1):
  API/offboard link: sends to API_HOST:API_PORT_BASE+i from local port API_LOCAL_BASE+i
  GCS link:          sends to GCS_HOST:GCS_PORT       from local port GCS_LOCAL_BASE+i
Both links take commands. Defaults are PX4's: 14540+i / 14580+i and 14550 / 18570+i.
--spec FILE.json describes every vehicle instead (docs/mavlink.md, "Vehicle spec file").
--signing-key FILE: MAVLink 2 signing on both links (docs/mavlink.md, "Signing").
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import time
from types import FrameType

from mavlink_common import signing
from mavlink_common.geo import GeoPoint
from mavlink_common.url import parse_mavlink_url
from sim_vehicles.cli_start import add_start_flag, held, serve_start
from sim_vehicles.physics.disturbance import Disturbance
from sim_vehicles.physics.params import VehicleParams
from sim_vehicles.physics.profiles import DEFAULT_PROFILE, PROFILE_NAMES
from sim_vehicles.runner import Runner
from sim_vehicles.spec import RunSpec, SpecError, load_spec
from sim_vehicles.vehicle import SimVehicle
from sim_vehicles.vehicle_config import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_GENERIC,
    MAV_AUTOPILOT_PX4,
    VehicleConfig,
)

DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)  # PX4's Zurich SITL home
SPEC_EXCLUSIVE = ("count", "start_positions", "sysids", "base_sysid", "home_lat", "home_lon",
                  "home_alt")  # fmt: skip
"""Options that --spec replaces (an error if given with it)."""
Vec3 = tuple[float, float, float]


class UsageError(ValueError):
    """A bad command line, explained."""


def parse_positions(text: str) -> list[Vec3]:
    """'x,y,z;x,y,z' or a JSON list of [x, y, z] -> NED metres."""
    text = text.strip()
    try:
        raw = (
            json.loads(text)
            if text.startswith("[")
            else [[float(c) for c in item.split(",")] for item in text.split(";") if item.strip()]
        )
    except ValueError as exc:
        raise UsageError(f"--start-positions: cannot parse {text!r}: {exc}") from exc
    out: list[Vec3] = []
    for i, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 3:
            raise UsageError(f"--start-positions: entry {i} must be x,y,z, got {p!r}")
        x, y, z = (float(c) for c in p)
        if z > 0:
            raise UsageError(f"--start-positions: entry {i} has z = {z} > 0 (below ground, NED)")
        out.append((x, y, z))
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim-vehicles",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--spec",
        default=None,
        metavar="FILE.json",
        help="vehicle spec file: world reference, and per vehicle sysid, instance, start, yaw, "
        "params, disturbances (replaces --count/--start-positions/--sysids/--base-sysid/--home-*)",
    )
    p.add_argument("--count", type=int, default=None, help="number of vehicles (default 1)")
    p.add_argument(
        "--start-positions",
        default=None,
        help="NED metres from the world reference: 'x,y,z;x,y,z' or JSON [[x,y,z],...]; "
        "default vehicle i at (0, 2i, 0)",
    )
    p.add_argument(
        "--sysids", default=None, help="explicit comma-separated system ids (else base+i)"
    )
    p.add_argument(
        "--base-sysid", type=int, default=None, help="system id of instance 0 (default 1)"
    )
    p.add_argument(
        "--in-air",
        action="store_true",
        help="start armed, hovering in HOLD (start z, or --in-air-height if z = 0)",
    )
    p.add_argument("--in-air-height", type=float, default=2.0, help="hover height [m] for --in-air")
    p.add_argument("--lockstep", action="store_true", help="advance only on answering setpoints")
    p.add_argument("--lockstep-timeout", type=float, default=1.0, help="wall seconds (default 1.0)")
    p.add_argument("--step-ms", type=int, default=20, help="control step [ms] (default 20)")
    p.add_argument(
        "--home-lat", type=float, default=None, help="world reference latitude [deg] (47.397742)"
    )
    p.add_argument(
        "--home-lon", type=float, default=None, help="world reference longitude [deg] (8.545594)"
    )
    p.add_argument(
        "--home-alt", type=float, default=None, help="world reference altitude AMSL [m] (488)"
    )
    p.add_argument(
        "--boot-age-s",
        type=float,
        default=0.0,
        help="report the clock (time_boot_ms, TIMESYNC) of a vehicle booted this long before "
        "the process started [s] (default 0; tests of the mission clock)",
    )
    p.add_argument(
        "--common-origin",
        action="store_true",
        help="all vehicles use the world reference as local origin",
    )
    p.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot", "generic"),
        default="px4",
        help="HEARTBEAT autopilot field and mode numbering (default px4; ardupilot: ArduCopter "
        "mode numbers, GUIDED_NOGPS = 20)",
    )
    p.add_argument(
        "--profile",
        choices=PROFILE_NAMES,
        default=DEFAULT_PROFILE,
        help="inner loop and airframe of every vehicle (default ideal; px4: PX4 1.18 controllers "
        "on the SIH quad; arducopter: ArduCopter on its SITL quad; docs/vehicle_profiles.md). "
        'With --spec: the profile of vehicles whose entry has no "profile"',
    )
    p.add_argument("--bind-host", default="127.0.0.1", help="local address of every socket")
    p.add_argument("--api-host", default="127.0.0.1")
    p.add_argument("--api-port-base", type=int, default=14540)
    p.add_argument("--api-local-base", type=int, default=14580)
    p.add_argument(
        "--api-url",
        default=None,
        metavar="URL",
        help="the API link of a single vehicle as a connection URL instead of UDP: "
        "tcpin://HOST:PORT (a TCP server, as ArduPilot SITL's 5760) or serial://DEVICE:BAUD "
        "(docs/connections.md)",
    )
    p.add_argument("--gcs-host", default="127.0.0.1")
    p.add_argument("--gcs-port", type=int, default=14550)
    p.add_argument("--gcs-local-base", type=int, default=18570)
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file (64 hex digits or 32 raw bytes, mode 0600): sign "
        "everything sent; reject unsigned/badly signed/replayed commands (read-only GCS "
        "requests stay allowed unsigned)",
    )
    p.add_argument("--tlog", default=None, metavar="DIR", help="record vehicle_<sysid>.tlog files")
    p.add_argument(
        "--duration", type=float, default=None, help="wall seconds to run (default: forever)"
    )
    p.add_argument("--log-level", default="WARNING")
    p.add_argument(
        "--exit-with-parent", action="store_true", help="stop when the launching process dies"
    )
    add_start_flag(p)  # sim_vehicles/cli_start.py: t = 0 from the launcher
    return p


def _vehicle_config(
    a: argparse.Namespace,
    instance: int,
    sysid: int,
    pos: Vec3,
    ref: GeoPoint,
    *,
    yaw_rad: float = 0.0,
    params: VehicleParams | None = None,
    disturbances: tuple[Disturbance, ...] = (),
    mission_start_s: float = 0.0,
    profile: str | None = None,
) -> VehicleConfig:
    if a.in_air and pos[2] == 0.0:
        pos = (pos[0], pos[1], -a.in_air_height)
    return VehicleConfig(
        sysid=sysid,
        start_world_ned_m=pos,
        world_ref=ref,
        api_local=(a.bind_host, a.api_local_base + instance),
        api_remote=(a.api_host, a.api_port_base + instance),
        gcs_local=(a.bind_host, a.gcs_local_base + instance),
        gcs_remote=(a.gcs_host, a.gcs_port),
        in_air=a.in_air,
        common_origin=a.common_origin,
        lockstep=a.lockstep,
        step_s=a.step_ms / 1000.0,
        lockstep_timeout_s=a.lockstep_timeout,
        autopilot_type={
            "px4": MAV_AUTOPILOT_PX4,
            "ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA,
            "generic": MAV_AUTOPILOT_GENERIC,
        }[a.autopilot],
        tlog_dir=a.tlog,
        yaw_rad=yaw_rad,
        params=params,
        profile=a.profile if profile is None else profile,
        disturbances=disturbances,
        mission_start_s=mission_start_s,
        signing_key=getattr(a, "signing_key_bytes", None),
        api_url=getattr(a, "api_url", None),
        boot_age_s=a.boot_age_s,
    )


def _check_common(a: argparse.Namespace) -> None:
    if not 1 <= a.step_ms <= 1000 or a.lockstep_timeout <= 0:
        raise UsageError("--step-ms must be in 1..1000 and --lockstep-timeout > 0")
    if not (math.isfinite(a.boot_age_s) and 0.0 <= a.boot_age_s <= 86_400.0):
        raise UsageError(f"--boot-age-s: must be in [0, 86400] s, got {a.boot_age_s!r}")
    if getattr(a, "api_url", None) is not None:
        try:
            url = parse_mavlink_url(a.api_url)
        except ValueError as exc:
            raise UsageError(f"--api-url: {exc}") from None
        if url.scheme not in ("tcpin", "serial", "udpin"):
            raise UsageError(
                f"--api-url: a vehicle serves its link: tcpin://, serial:// or udpin://, "
                f"not {url.scheme}://"
            )
    a.signing_key_bytes = None
    if getattr(a, "signing_key", None) is not None:
        try:
            a.signing_key_bytes = signing.load_key(a.signing_key)
        except signing.SigningKeyError as exc:
            raise UsageError(f"--signing-key: {exc}") from None


def build_configs(a: argparse.Namespace) -> list[VehicleConfig]:
    """Validated per-vehicle configs from parsed options (raises UsageError)."""
    if a.spec is not None:
        given = [o for o in SPEC_EXCLUSIVE if getattr(a, o) is not None]
        if given:
            opts = ", ".join("--" + o.replace("_", "-") for o in given)
            raise UsageError(f"--spec replaces {opts}: give the vehicles in the spec file only")
        try:
            spec = load_spec(a.spec, a.profile)
        except SpecError as exc:
            raise UsageError(str(exc)) from None
        return build_spec_configs(a, spec)
    positions = parse_positions(a.start_positions) if a.start_positions else None
    count = a.count if a.count is not None else (len(positions) if positions else 1)
    if count < 1:
        raise UsageError(f"--count must be >= 1, got {count}")
    if positions is None:
        positions = [(0.0, 2.0 * i, 0.0) for i in range(count)]
    if len(positions) != count:
        raise UsageError(f"--start-positions has {len(positions)} entries for --count {count}")
    if a.sysids:
        sysids = [int(s) for s in a.sysids.split(",")]
        if len(sysids) != count:
            raise UsageError(f"--sysids has {len(sysids)} ids for {count} vehicles")
    else:
        base = a.base_sysid if a.base_sysid is not None else 1
        sysids = [base + i for i in range(count)]
    dup = sorted({s for s in sysids if sysids.count(s) > 1})
    if dup:
        raise UsageError(f"duplicate system ids {dup}: a GCS tells vehicles apart only by sysid")
    bad = [s for s in sysids if not 1 <= s <= 254]
    if bad:
        raise UsageError(f"system ids must be in 1..254 (255 is the GCS), got {bad}")
    _check_common(a)
    if a.api_url is not None and count != 1:
        raise UsageError(f"--api-url names one link: give it with a single vehicle, not {count}")
    h = DEFAULT_HOME
    try:
        ref = GeoPoint(
            h.lat_deg if a.home_lat is None else a.home_lat,
            h.lon_deg if a.home_lon is None else a.home_lon,
            h.alt_m if a.home_alt is None else a.home_alt,
        )
    except ValueError as exc:
        raise UsageError(f"--home-*: {exc}") from exc
    return [
        _vehicle_config(a, i, sysid, pos, ref)
        for i, (sysid, pos) in enumerate(zip(sysids, positions, strict=True))
    ]


def build_spec_configs(a: argparse.Namespace, spec: RunSpec) -> list[VehicleConfig]:
    """Per-vehicle configs from a validated spec and the remaining options (raises UsageError)."""
    _check_common(a)
    if a.api_url is not None and len(spec.vehicles) != 1:
        raise UsageError(
            f"--api-url names one link: {spec.source} has {len(spec.vehicles)} vehicles, not 1"
        )
    top = max(v.instance for v in spec.vehicles)
    highest = max(a.api_port_base, a.api_local_base, a.gcs_local_base) + top
    if highest > 65535:
        i = next(i for i, v in enumerate(spec.vehicles) if v.instance == top)
        raise UsageError(
            f"{spec.source}: vehicles[{i}].instance: {top} puts a port at {highest} > 65535"
        )
    return [
        _vehicle_config(
            a,
            v.instance,
            v.sysid,
            v.start_ned_m,
            spec.world,
            yaw_rad=v.yaw_rad,
            params=v.params,
            profile=v.profile,
            disturbances=v.disturbances,
            mission_start_s=spec.mission_start_s,
        )
        for v in spec.vehicles
    ]


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=a.log_level.upper(), format="%(asctime)s %(name)s %(message)s")
    try:
        configs = build_configs(a)
        if a.start_from_stdin:
            if a.lockstep:
                raise UsageError("--start-from-stdin: lockstep's t = 0 is step 0 (drop one)")
            configs = held(configs)
    except UsageError as exc:
        print(f"sim-vehicles: {exc}", file=sys.stderr)
        return 2
    vehicles: list[SimVehicle] = []
    try:
        for c in configs:
            vehicles.append(SimVehicle(c, time.monotonic()))
    except (OSError, ValueError) as exc:
        for v in vehicles:
            v.close()
        print(f"sim-vehicles: {exc}", file=sys.stderr)
        return 2
    runner = Runner(vehicles, a.lockstep, a.step_ms / 1000.0)

    def _stop(signum: int, frame: FrameType | None) -> None:
        runner.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if a.exit_with_parent:
        import os
        import threading

        parent = os.getppid()

        def _watch() -> None:  # a launcher killed with SIGKILL cannot stop us: notice re-parenting
            while not runner.wait_stop(0.5):
                if os.getppid() != parent:
                    runner.stop()

        threading.Thread(target=_watch, daemon=True).start()
    for c in configs:
        api = c.api_url or f"{c.api_local[1]} -> {c.api_remote[0]}:{c.api_remote[1]}"
        print(
            f"vehicle sysid {c.sysid}: api {api}, "
            f"gcs {c.gcs_local[1]} -> {c.gcs_remote[0]}:{c.gcs_remote[1]}"
            f"{', lockstep' if c.lockstep else ''}{', in air' if c.in_air else ''}"
            f"{', signed' if c.signing_key is not None else ''}"
            f"{f', profile {c.profile}' if c.profile != DEFAULT_PROFILE else ''}",
            flush=True,
        )
    # Ready: the launcher's one protocol (mavformation/launch/readiness.py), a JSON line on stdout.
    print(json.dumps({"ready": "sim-vehicles", "vehicles": [c.sysid for c in configs]}), flush=True)
    if a.start_from_stdin:
        serve_start(vehicles)
    try:
        stats = runner.run(a.duration)
    finally:
        runner.close()
    summary = {
        "ticks": stats.ticks,
        "overruns": stats.overruns,
        "cpu_s": round(stats.cpu_s, 3),
        "wall_s": round(stats.wall_s, 3),
        "vehicles": {v.sysid: {"steps": v.k, **v.counters.counts} for v in vehicles},
    }
    print("SUMMARY " + json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
