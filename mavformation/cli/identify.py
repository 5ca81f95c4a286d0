"""`mavformation identify` command line (the procedure: identify.py; the fit: identify_fit.py)."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported by run_cli: pymavlink stays off every other command's start
    from mavformation.agent.identify import IdentifyResult, Record

EXIT_REFUSED, EXIT_FAILED = 3, 4


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML: mass, g, world reference, control period")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--vehicle-id", type=int, required=True, help="its MAVLink system id")
    p.add_argument("--api-port", type=int, help="UDP port to listen on (default 14540 + index)")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default="auto")
    p.add_argument("--hover-thrust", type=float, help="normalized hover thrust override")
    p.add_argument("--ardupilot-hold-mode", type=int, default=5,
                   help="ArduPilot mode number of the hand-back (5 LOITER; 4 GUIDED holds without "
                   "a pilot's throttle)")  # fmt: skip
    # The steps' defaults are IdentifyConfig's (mavformation/agent/identify.py), filled in by
    # run_cli: that module imports pymavlink, which every other command's start does without.
    p.add_argument("--tilt-deg", type=float, help="tilt step [deg] (default 3)")
    p.add_argument("--thrust-step", type=float, help="vertical step [m/s^2] (default 1)")
    p.add_argument("--step-s", type=float, help="step length [s] (default 1)")
    p.add_argument("--repeats", type=int, help="steps per axis and sign (default 2)")
    p.add_argument("--json", metavar="FILE", help="also write the fit and the record as JSON")


def run_cli(args: argparse.Namespace) -> int:
    """`mavformation identify`: exit 0 with the [controller] values printed, 2 bad input, 3
    refused (nothing commanded), 4 failed (vehicle back in hold)."""
    from mavformation.adapters.mavlink.config import PX4_API_PORT_BASE, MavlinkLinkConfig
    from mavformation.adapters.mavlink.link import LinkError, MavlinkVehicleLink
    from mavformation.agent.identify import (
        IdentifyConfig,
        IdentifyFailed,
        IdentifyRefused,
        identify,
    )
    from mavformation.scenario.load import load_scenario

    d = IdentifyConfig()  # the defaults of the flags left out

    def given(value: float | None, default: float) -> float:
        return default if value is None else value

    sc = load_scenario(args.scenario, args.set)
    ids = [v.vehicle_id for v in sc.vehicles]
    if args.vehicle_id not in ids:
        print(f"error: {args.scenario}: --vehicle-id {args.vehicle_id}: not a vehicle of the "
              f"scenario (vehicles are: {', '.join(map(str, ids))})", file=sys.stderr)  # fmt: skip
        return 2
    port = args.api_port or PX4_API_PORT_BASE + ids.index(args.vehicle_id)
    try:
        cfg = IdentifyConfig(
            tilt_step_deg=given(args.tilt_deg, d.tilt_step_deg),
            thrust_step_m_s2=given(args.thrust_step, d.thrust_step_m_s2),
            step_s=given(args.step_s, d.step_s),
            repeats=d.repeats if args.repeats is None else args.repeats,
            ts_s=sc.controller.ts_s,
        )  # fmt: skip
        link_cfg = MavlinkLinkConfig(
            mass_kg=sc.controller.mass_kg, g_m_s2=sc.controller.g_m_s2, world_ref=sc.world,
            listen_port=port, vehicle_sysid=args.vehicle_id, autopilot=args.autopilot,
            hover_thrust_norm=args.hover_thrust, ardupilot_hold_mode=args.ardupilot_hold_mode,
        )  # fmt: skip
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    say = functools.partial(print, file=sys.stderr, flush=True)
    with MavlinkVehicleLink(link_cfg) as link:
        try:
            info = link.connect(timeout_s=30.0)
            say(f"vehicle {info.sysid} ({info.kind.value}) on UDP {port}")
            res = identify(link, cfg, sc.controller.mass_kg, sc.controller.g_m_s2, say)
        except (IdentifyRefused, LinkError) as exc:
            print(f"identify refused: {exc}", file=sys.stderr)
            return EXIT_REFUSED
        except IdentifyFailed as exc:
            print(f"identify failed: {exc}", file=sys.stderr)
            if args.json and exc.record is not None:
                out = {"error": str(exc), "record": record_json(exc.record)}
                Path(args.json).write_text(json.dumps(out, indent=1))
            return EXIT_FAILED
    say(res.table())
    if args.json:
        Path(args.json).write_text(json.dumps(result_json(res), indent=1))
    print(f"# measured on vehicle {args.vehicle_id} ({res.kind}); put in a scenario by hand")
    print(res.controller_toml(), end="")
    return 0


def result_json(res: IdentifyResult) -> dict[str, object]:
    from mavformation.agent.identify import AXES

    r = res.record
    return {
        "kind": res.kind,
        "axes": {n: dataclasses.asdict(f) for n, f in zip(AXES, res.fits, strict=True)},
        "hover_thrust_norm": res.hover_thrust_norm,
        "hover_thrust_assumed": res.hover_thrust_assumed,
        "max_tilt_deg": res.max_tilt_deg,
        "controller": {
            "inner_loop_tau_s": list(res.tau_s),
            "inner_loop_delay_steps": res.delay_steps,
        },
        "record": record_json(r),
    }


def record_json(r: Record) -> dict[str, object]:
    return {
        "t_s": r.t_s.tolist(),
        "u_enu_m_s2": r.u_enu_m_s2.tolist(),
        "vel_enu_m_s": r.vel_enu_m_s.tolist(),
        "pos_enu_m": r.pos_enu_m.tolist(),
        "excited_axis": r.excited_axis.tolist(),
    }
