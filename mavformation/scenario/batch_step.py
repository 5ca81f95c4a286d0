"""Step 2 of the offline runner for the whole swarm at once: every agent's QP data, then their
MPCs solved together (core.mpc_batch), then every agent's command.

Each agent keeps its own state and its own solver workspace, and the batch computes each
vehicle's numbers with the same operations as a lone ``FormationMpc.solve``, so a run writes the
same telemetry bytes as when every agent steps alone (tests/test_telemetry_digests.py,
tests/core/test_mpc_batch.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from mavformation.agent.control import AgentLoop, PendingStep, StepReport
from mavformation.core.mpc import MpcBatch, MpcStep

F64 = NDArray[np.float64]


def _stack(arrays: Sequence[F64]) -> F64:
    """(B, ...) from per-vehicle arrays; collision bounds of shape (3,) and (N, 3) side by side
    are broadcast to (N, 3) (max/min with the box bounds give the same numbers either way)."""
    shape = max((a.shape for a in arrays), key=len)
    if all(a.shape == shape for a in arrays):
        return np.stack(arrays)
    return np.stack([np.broadcast_to(a, shape) for a in arrays])


class SwarmStep:
    """The agents of ``loops`` acting together: ``act()`` is each loop's ``act()``, in order."""

    def __init__(self, loops: Sequence[AgentLoop]) -> None:
        self.loops = tuple(loops)
        groups: dict[tuple[int, bool], list[int]] = {}
        for i, loop in enumerate(self.loops):  # one batch per config, half-space block or none
            mpc = loop.agent.mpc
            groups.setdefault((id(mpc.qp), mpc.separation_block is None), []).append(i)
        self._groups = [
            (idx, MpcBatch([self.loops[i].agent.mpc for i in idx])) for idx in groups.values()
        ]

    def act(self) -> list[StepReport]:
        """Every loop's step from the own states sensed since the last ``act`` (each loop must
        have one: the offline runner publishes every vehicle's state before any agent acts)."""
        pending: list[PendingStep] = []
        for loop in self.loops:
            p = loop.begin_act()
            if p is None:
                raise RuntimeError(f"vehicle {loop.agent.cfg.vehicle_id}: no own state to act on")
            pending.append(p)
        results: list[MpcStep | None] = [None] * len(pending)
        for idx, batch in self._groups:
            ps = [pending[i] for i in idx]
            seps = [p.separation for p in ps]
            steps = batch.solve(
                np.stack([p.xi for p in ps]),
                np.stack([p.u_prev_enu_m_s2 for p in ps]),
                np.stack([p.ref_enu_m for p in ps]),
                _stack([p.safe_lo_enu_m for p in ps]),
                _stack([p.safe_hi_enu_m for p in ps]),
                None if all(s is None for s in seps) else seps,
            )
            for i, step in zip(idx, steps, strict=True):
                results[i] = step
        reports = []
        for loop, p, res in zip(self.loops, pending, results, strict=True):
            assert res is not None
            reports.append(loop.end_act(p, res))
        return reports
