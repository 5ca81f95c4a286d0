"""Entity paths of a mavformation recording, with units and frames (docs/view.md lists them).

World entities are in the scenario's ENU world frame (x East, y North, z Up), metres; the one
timeline is ``TIMELINE``: mission time t (s, a duration; t = 0 is the mission start).
"""

from __future__ import annotations

TIMELINE = "t"  # mission time [s]
WORLD = "world"  # ENU, m (ViewCoordinates RIGHT_HAND_Z_UP)
STRUCTURE = "world/structure"  # the virtual structure's frame (40)-(42): origin + heading psi
SLOTS = "world/structure/slots"  # slot offsets rho_d in the structure's frame, m


def vehicle(vid: int) -> str:
    return f"world/vehicles/{vid}"


def body(vid: int) -> str:
    """Transform3D: body FLU -> ENU (pose flown: the vehicle's attitude when known, else the
    commanded one); its static geometry (arms, protection sphere of radius l) is in body FLU."""
    return f"{vehicle(vid)}/body"


def trail(vid: int) -> str:
    """LineStrips3D: the last ``TRAIL_S`` seconds of positions, ENU m."""
    return f"{vehicle(vid)}/trail"


def reference(vid: int) -> str:
    """Points3D: the reference slot r_d(k), ENU m."""
    return f"{vehicle(vid)}/reference"


def plan(vid: int) -> str:
    """LineStrips3D: Y_N of (27), the positions the MPC predicted for k+1..k+N, ENU m."""
    return f"{vehicle(vid)}/plan"


def band(vid: int) -> str:
    """Boxes3D: the region the merged collision rows (30)-(34) leave to the vehicle's first
    predicted position, clipped to ``BAND_SPAN_M`` around it; empty when no row is active."""
    return f"{vehicle(vid)}/band"


def constraints(vid: int) -> str:
    """LineStrips3D: one segment to each neighbour whose rows are in this step's QP."""
    return f"{vehicle(vid)}/constraints"


def disturbance(vid: int) -> str:
    """Arrows3D at the vehicle: the disturbance force, ENU, ``ARROW_M_PER_N`` m per N; empty
    while none acts."""
    return f"{vehicle(vid)}/disturbance"


def tilt(vid: int, which: str) -> str:
    """Scalars, degrees: ``commanded``, ``actual`` (when the attitude is known), ``limit``
    (phi_max of the thrust cone)."""
    return f"plots/vehicles/{vid}/tilt_deg/{which}"


def thrust(vid: int, which: str) -> str:
    """Scalars, N: ``commanded`` (|f|), ``min`` and ``max`` (f_min, f_max)."""
    return f"plots/vehicles/{vid}/thrust_n/{which}"


def tracking_error(vid: int) -> str:
    """Scalars, m: |r - r_d|."""
    return f"plots/vehicles/{vid}/tracking_error_m"


def pair(i: int, j: int, what: str) -> str:
    """Scalars, m: ``distance`` (|r_i - r_j|), ``axis_<a>`` (|r_i,a - r_j,a|) and ``D_<a>``
    (the pair's d_a, the larger of the two vehicles' rules) for every axis a with d_a > 0."""
    return f"plots/pairs/{i}-{j}/{what}"


TRAIL_S = 10.0  # trail length, s
TRAIL_EVERY_S = 0.1  # trail sampling (and logging) period, s
BAND_SPAN_M = 1.0  # half-width of a band's unbounded sides, m
ARROW_M_PER_N = 0.5  # disturbance arrow length per newton, m/N
AXES = "xyz"
