"""The neighbour table's same-step lookups (lockstep): a neighbour with no rule waits for no one,
so it may run any number of steps ahead; ``at_step`` must still give its state of the asked step.

This was the cause of the px4-profile lockstep differences of Fig 9(b): vehicle 1 (no rule)
ran 256 steps ahead of vehicle 2 on a loaded machine, the table kept only the newest 256 states,
and vehicle 2 solved its step with vehicle 1's newest state instead of the step's."""

from __future__ import annotations

import numpy as np

from mavformation.adapters.zenoh.neighbour_table import HISTORY, NeighbourTable
from mavformation.agent.ports import NeighbourState

TS_S = 0.02


def _state(vid: int, seq: int) -> NeighbourState:
    pos = np.array([0.0, 0.001 * seq, 2.0])  # a position that tells the steps apart
    return NeighbourState(vid, seq * TS_S, pos, np.zeros(3), seq)


def test_a_lockstep_table_finds_a_step_however_far_ahead_the_neighbour_runs() -> None:
    table = NeighbourTable(keep_steps=True)
    lead = 4 * HISTORY
    for seq in range(lead + 1):  # vehicle 1 is `lead` steps ahead before we ask for step 0
        assert table.accept(_state(1, seq), seq * TS_S) is None
    for seq in range(lead + 1):
        assert table.at_step(seq)[1].seq == seq
        table.accept(_state(1, lead + 1 + seq), 0.0)  # it keeps running ahead
    # each lookup dropped what no later one needs: only the states from the last step asked on
    kept = [st.seq for st in table._history[1]]
    assert kept == list(range(lead, 2 * lead + 2))


def test_a_step_between_two_states_gives_the_newest_older_one_and_a_later_start_the_newest() -> (
    None
):
    table = NeighbourTable(keep_steps=True)
    for seq in (10, 12, 15):
        table.accept(_state(1, seq), 0.0)
    assert table.at_step(9)[1].seq == 15  # nothing at or before step 9: its newest
    assert table.at_step(11)[1].seq == 10
    assert table.at_step(12)[1].seq == 12
    assert table.at_step(14)[1].seq == 12
    assert table.at_step(99)[1].seq == 15


def test_a_real_time_table_keeps_the_newest_history_states() -> None:
    table = NeighbourTable()
    for seq in range(3 * HISTORY):
        table.accept(_state(1, seq), 0.0)
    assert len(table._history[1]) == HISTORY
    assert table.at_step(3 * HISTORY - HISTORY)[1].seq == 2 * HISTORY


def test_a_rejoined_neighbour_starting_its_seq_over_is_looked_up_on_its_new_numbers() -> None:
    table = NeighbourTable(keep_steps=True)
    for seq in range(900, 905):
        table.accept(_state(1, seq), 0.0)
    table.token_alive(1)
    table.token_gone(1)
    table.token_alive(1)  # back after a restart
    for seq in range(3):
        assert table.accept(_state(1, seq), 0.0) is None
    assert table.at_step(1)[1].seq == 1
    assert table.at_step(950)[1].seq == 2
