"""core.mpc_batch: a vehicle's solve in a batch is bit for bit its solve alone.

Each vehicle of a batch has a twin FormationMpc stepped alone on the same data over a closed
loop of steps (its u(k-1) is its own last command), so both OSQP workspaces see the same warm
starts; the collision bounds are chosen so that some steps keep the unconstrained optimum and
others need the solver. Every field of every MpcStep must be equal (the solver's timer aside).
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from mavformation.core.mpc import FormationMpc, MpcBatch, MpcStep
from mavformation.core.params import MpcConfig

B, STEPS = 5, 40


def _equal(a: MpcStep, b: MpcStep) -> None:
    for name in ("u_enu_m_s2", "delta_u", "predicted_y_enu_m"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.tobytes() == y.tobytes(), name  # bits, signed zeros included
    for name in ("status", "iterations", "rescued", "delta_u_finite"):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("max_violation_m", "hard_violation_n", "delta_u_violation_m_s2"):
        assert np.float64(getattr(a, name)).tobytes() == np.float64(getattr(b, name)).tobytes()


def _instances(
    rng: np.random.Generator, mpc: FormationMpc, per_step_bounds: bool
) -> tuple[np.ndarray, ...]:
    n, nx = mpc.cfg.horizon_n, mpc.Phi.shape[1]
    xi = np.concatenate(
        [rng.normal(scale=0.02, size=(B, nx - 3)), rng.normal(size=(B, 3)) + 2.0], axis=1
    )
    # References near the free prediction (the |Delta u| rows rarely bind), at most 3 cm off.
    free = np.stack([mpc.Phi @ x for x in xi]).reshape(B, n, 3)
    ref = free + rng.normal(scale=0.01, size=(B, 1, 3))
    # A neighbour 0.3-1.5 m to the side: its row binds on some steps and vehicles, not others.
    side = rng.uniform(0.05, 1.0, size=(B, 3)) * rng.choice([-1.0, 1.0], size=(B, 3))
    wall = xi[:, 6:9] + side
    on = rng.random((B, 3)) < 0.5
    lo = np.where(on & (side < 0), wall, -np.inf)
    hi = np.where(on & (side > 0), wall, np.inf)
    if per_step_bounds:  # neighbour_motion_bounds' (N, 3) form, drifting over the horizon
        drift = np.linspace(0.0, 0.3, n)[None, :, None]
        lo, hi = lo[:, None, :] + drift, hi[:, None, :] + drift
    return xi, ref, lo, hi


@pytest.mark.parametrize(
    ("solver", "per_step_bounds", "extra"),
    [
        ("osqp", False, {}),
        ("osqp", True, {"altitude_band_m": 0.5}),
        ("osqp", False, {"inner_loop_tau_s": (0.1, 0.1, 0.2)}),
        ("daqp", True, {}),
    ],
)
def test_a_vehicle_in_a_batch_solves_as_alone(
    solver: str, per_step_bounds: bool, extra: dict[str, object]
) -> None:
    if importlib.util.find_spec(solver) is None:
        pytest.skip(f"{solver} not installed")
    cfg = MpcConfig(solver=solver, **extra)  # type: ignore[arg-type]
    alone = [FormationMpc(cfg) for _ in range(B)]
    batch = MpcBatch([FormationMpc(cfg) for _ in range(B)])
    rng = np.random.default_rng(7)
    u_prev = np.zeros((B, 3))
    paths = {"free": 0, "solver": 0}
    for _ in range(STEPS):
        xi, ref, lo, hi = _instances(rng, alone[0], per_step_bounds)
        got = batch.solve(xi, u_prev, ref, lo, hi)
        for i in range(B):
            want = alone[i].solve(xi[i], u_prev[i], ref[i], lo[i], hi[i])
            _equal(got[i], want)
            paths["free" if want.iterations == 0 else "solver"] += 1
        u_prev = np.stack([s.u_enu_m_s2 for s in got])
    assert paths["free"] > 0 and paths["solver"] > 0, paths  # both paths were compared


def test_a_batch_takes_one_qp_shape_only() -> None:
    with pytest.raises(ValueError, match="one config"):
        MpcBatch([FormationMpc(MpcConfig()), FormationMpc(MpcConfig(horizon_n=40))])
    with pytest.raises(ValueError, match="no controllers"):
        MpcBatch([])
