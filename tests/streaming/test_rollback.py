"""``StateSnapshot`` copies the containers of the state objects so that a restore undoes every
structural change, nested ones included, and shares everything else."""

from typing import NamedTuple

import torch

from polarstream.streaming.rollback import StateSnapshot


class _Record(NamedTuple):
    values: list


class _State:
    def __init__(self):
        self.rows = [torch.zeros(2), torch.ones(2)]
        self.nested = [[None, None], [None]]          # e.g. a memory's per-block sector maps
        self.table = {"a": [1], "b": {"c": 2}}
        self.pair = (["x"], 3)
        self.records = [_Record([0])]
        self.count = 0


def test_a_restore_undoes_structural_changes_at_every_depth(rng):
    state = _State()
    tensor, record = state.rows[0], state.records[0]
    snapshot = StateSnapshot(state, None)
    state.rows.append(torch.full((2,), float(rng.random())))
    state.rows[0] = torch.ones(3)
    state.nested[0][1] = torch.ones(1)
    state.nested[1].append(5)
    state.table["a"].append(2)
    state.table["b"]["d"] = 4
    state.table["new"] = 1
    state.pair[0].append("y")
    state.records.append(_Record([1]))
    state.count = int(rng.integers(1, 100))
    state.extra = "added"
    snapshot.restore()
    assert len(state.rows) == 2 and state.rows[0] is tensor  # tensors are shared, not copied
    assert state.nested == [[None, None], [None]]
    assert state.table == {"a": [1], "b": {"c": 2}} and state.pair == (["x"], 3)
    assert len(state.records) == 1 and state.records[0] is record  # named tuples are shared
    assert state.count == 0 and not hasattr(state, "extra")
    state.rows.append(1)  # a second restore starts again from the snapshot
    snapshot.restore()
    assert len(state.rows) == 2
