"""Translational model of the paper: eqs (13)-(29)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from mavformation.core.model import (
    continuous_model,
    discretise,
    incremental_model,
    incremental_state,
    interleave,
    prediction_matrices,
)

TS = 0.02


def test_continuous_model_is_eqs_15_to_18() -> None:
    A, B, C = continuous_model()
    # Source: paper eq (15): r' = v on each axis of x = [rx vx ry vy rz vz]
    A_paper = np.zeros((6, 6))
    A_paper[0, 1] = A_paper[2, 3] = A_paper[4, 5] = 1.0
    # Source: paper eq (16): u drives the velocities
    B_paper = np.zeros((6, 3))
    B_paper[1, 0] = B_paper[3, 1] = B_paper[5, 2] = 1.0
    # Source: paper eq (18): y = r
    C_paper = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 0, 1, 0, 0, 0],
            [0, 0, 0, 0, 1, 0],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(A, A_paper)
    np.testing.assert_array_equal(B, B_paper)
    np.testing.assert_array_equal(C, C_paper)


def test_discrete_model_is_eqs_20_21_exactly_as_printed() -> None:
    Ad, Bd, Cd = discretise(TS)
    # Source: paper eq (20), entries as printed (exact equality: 0.02 is the same double)
    Ad_paper = np.array(
        [
            [1, 0.02, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 1, 0.02, 0, 0],
            [0, 0, 0, 1, 0, 0],
            [0, 0, 0, 0, 1, 0.02],
            [0, 0, 0, 0, 0, 1],
        ]
    )
    # Source: paper eq (21); 0.02**2 / 2 evaluates to the double 0.0002, so equality is exact
    Bd_paper = np.array(
        [
            [0.0002, 0, 0],
            [0.02, 0, 0],
            [0, 0.0002, 0],
            [0, 0.02, 0],
            [0, 0, 0.0002],
            [0, 0, 0.02],
        ]
    )
    np.testing.assert_array_equal(Ad, Ad_paper)
    np.testing.assert_array_equal(Bd, Bd_paper)
    # Source: paper, after eq (21): "Cd remains equal to C"
    np.testing.assert_array_equal(Cd, continuous_model()[2])


@pytest.mark.parametrize("ts", [0.02, 0.01, 0.1, 0.5])
def test_euler_equals_zoh_because_a_is_nilpotent(ts: float) -> None:
    """The paper calls (20)-(21) Euler; with Bd's Ts^2/2 they are the exact ZOH discretisation."""
    A, B, _ = continuous_model()
    np.testing.assert_array_equal(A @ A, np.zeros((6, 6)))  # nilpotent: A^2 = 0 exactly
    Ad, Bd, _ = discretise(ts)
    # Euler for Ad: I + A Ts (exact because expm(A Ts) = I + A Ts)
    np.testing.assert_array_equal(Ad, np.eye(6) + A * ts)
    # ZOH via the augmented matrix exponential expm([[A, B], [0, 0]] Ts) = [[Ad, Bd], [0, I]].
    # scipy's expm is accurate to ~1e-15 relative here; 1e-13 absolute leaves margin.
    aug = np.zeros((9, 9))
    aug[:6, :6] = A
    aug[:6, 6:] = B
    E = scipy.linalg.expm(aug * ts)
    np.testing.assert_allclose(Ad, E[:6, :6], rtol=0, atol=1e-13)
    np.testing.assert_allclose(Bd, E[:6, 6:], rtol=0, atol=1e-13)


def test_incremental_model_blocks_eqs_24_to_26() -> None:
    Ad, Bd, Cd = discretise(TS)
    A, B, C = incremental_model(TS)
    assert A.shape == (9, 9) and B.shape == (9, 3) and C.shape == (3, 9)
    # Source: paper eq (24): A = [[Ad, 0_6x3], [Cd Ad, I3]]
    np.testing.assert_array_equal(A[:6, :6], Ad)
    np.testing.assert_array_equal(A[:6, 6:], np.zeros((6, 3)))
    np.testing.assert_array_equal(A[6:, :6], Cd @ Ad)
    np.testing.assert_array_equal(A[6:, 6:], np.eye(3))
    # Source: paper eq (25): B = [Bd; Cd Bd]
    np.testing.assert_array_equal(B[:6], Bd)
    np.testing.assert_array_equal(B[6:], Cd @ Bd)
    # Source: paper eq (26): C = [0_3x6 I3]
    np.testing.assert_array_equal(C[:, :6], np.zeros((3, 6)))
    np.testing.assert_array_equal(C[:, 6:], np.eye(3))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_incremental_model_reproduces_the_plant(seed: int) -> None:
    """xi(k) = [x(k) - x(k-1); y(k)] (23) propagated by (22) equals the plant (19) in increments."""
    rng = np.random.default_rng(seed)
    Ad, Bd, Cd = discretise(TS)
    A, B, C = incremental_model(TS)
    x_prev, u_prev = rng.normal(size=6), rng.normal(size=3)
    x = Ad @ x_prev + Bd @ u_prev  # (22) holds for states that obey the plant (19)
    xi = incremental_state(x[0::2], x[1::2], x_prev[0::2], x_prev[1::2])
    np.testing.assert_array_equal(xi, np.concatenate([x - x_prev, Cd @ x]))
    for _ in range(20):
        u = u_prev + rng.normal(size=3)
        x_next = Ad @ x + Bd @ u
        xi = A @ xi + B @ (u - u_prev)
        # Round-off only: values O(10), 20 steps of float64 sums; 1e-12 absolute is ample.
        np.testing.assert_allclose(xi, np.concatenate([x_next - x, Cd @ x_next]), atol=1e-12)
        np.testing.assert_allclose(C @ xi, Cd @ x_next, atol=1e-12)
        x, u_prev = x_next, u


def test_interleave() -> None:
    np.testing.assert_array_equal(
        interleave(np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])),
        [1.0, 4.0, 2.0, 5.0, 3.0, 6.0],
    )


def _naive_prediction(xi: np.ndarray, dU: np.ndarray, n: int, m: int) -> np.ndarray:
    """Simulate xi(k+1) = A xi + B du step by step (du = 0 after M) and stack y(k+1..k+N)."""
    A, B, C = incremental_model(TS)
    ys = []
    for i in range(n):
        du = dU[3 * i : 3 * i + 3] if i < m else np.zeros(3)
        xi = A @ xi + B @ du
        ys.append(C @ xi)
    return np.concatenate(ys)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    nm=st.sampled_from([(80, 5), (10, 1), (7, 7), (25, 3)]),
)
def test_prediction_matrices_match_a_naive_simulation(seed: int, nm: tuple[int, int]) -> None:
    """Y_N = G dU + Phi xi (27)-(29) equals the step-by-step simulation."""
    n, m = nm
    rng = np.random.default_rng(seed)
    G, Phi = prediction_matrices(TS, n, m)
    assert G.shape == (3 * n, 3 * m) and Phi.shape == (3 * n, 9)
    xi = rng.normal(scale=3.0, size=9)
    dU = rng.normal(size=3 * m)
    Y = _naive_prediction(xi, dU, n, m)
    # Round-off: 1e-12 absolute, and 1e-12 relative for the larger outputs (|Y| up to ~500 m here,
    # where a few ulps of float64 are ~1e-13; measured worst 3e-15 relative).
    np.testing.assert_allclose(G @ dU + Phi @ xi, Y, rtol=1e-12, atol=1e-12)


def test_prediction_matrices_block_structure() -> None:
    n, m = 80, 5
    A, B, C = incremental_model(TS)
    G, Phi = prediction_matrices(TS, n, m)
    for i in range(1, n + 1):
        rows = slice(3 * (i - 1), 3 * i)
        # Source: paper eq (29): F = [C A; C A^2; ...] xi
        np.testing.assert_allclose(Phi[rows], C @ np.linalg.matrix_power(A, i), atol=1e-12)
        for j in range(1, m + 1):
            block = G[rows, 3 * (j - 1) : 3 * j]
            if j > i:  # Source: paper eq (28): zero above the block diagonal
                np.testing.assert_array_equal(block, np.zeros((3, 3)))
            else:  # Source: paper eq (28): G[i, j] = C A^(i-j) B
                ref = C @ np.linalg.matrix_power(A, i - j) @ B
                np.testing.assert_allclose(block, ref, atol=1e-12)
    # First block column: the response of y(k+i) to a unit step of u at k, i.e. the position of
    # a double integrator after i steps at unit acceleration from rest, Ts^2 i^2 / 2 (exact ZOH),
    # on the diagonal only (the axes are decoupled).
    for i in range(1, n + 1):
        p = i - 1  # steps after a unit increment applied at the first step
        expected = TS**2 * (p + 1) ** 2 / 2.0  # position after p+1 steps at unit acceleration
        np.testing.assert_allclose(G[3 * p : 3 * p + 3, :3], expected * np.eye(3), atol=1e-14)
