"""The simulator's parts held together: the joint-index cache, the gain path, the tables."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepnoma import actions as J
from deepnoma.config import load_config
from deepnoma.envs import NomaSimulator

_PAPER = load_config("paper_2uav").scenario
_OPS = st.lists(
    st.sampled_from(["assign", "assign_rows", "reset_rows", "step", "step_active", "restore"]),
    min_size=1,
    max_size=8,
)


@settings(max_examples=25, deadline=None)
@given(_OPS, st.integers(0, 2**31))
def test_the_kept_joint_index_is_that_of_the_current_cells_after_every_change(ops, seed):
    """Whatever changes the cells (a new tensor, some rows reset or stepped, a restored state),
    the joint index, the observation table's rows and the association tables read the cells
    that are there now; what was handed out before keeps its values."""
    g = torch.Generator().manual_seed(seed)
    sim = NomaSimulator(_PAPER, batch_size=64, seed=seed)
    plain = NomaSimulator(_PAPER, batch_size=64, seed=seed)
    plain._tabulate = False  # the keyed association, computed from the cells each slot
    saved = sim.get_state()
    for op in ops:
        before = sim.index
        kept = before.clone()
        sim.joint_index()  # made and kept for the cells of now
        if op == "assign":
            sim.index = torch.randint(sim.n_cells, (64, 2), generator=g)
        elif op == "assign_rows":
            cells = sim.index.clone()
            cells[torch.rand(64, generator=g) < 0.5] = torch.tensor([3, 150])
            sim.index = cells
        elif op == "reset_rows":
            sim.reset(torch.rand(64, generator=g) < 0.5)
        elif op in ("step", "step_active"):
            active = None if op == "step" else torch.rand(64, generator=g) < 0.5
            plain.set_state(sim.get_state())
            action = torch.randint(4, (64, 2), generator=g)
            out, ref = sim.step(action, active=active), plain.step(action, active=active)
            assert torch.equal(out.rewards.central, ref.rewards.central)
            assert torch.equal(out.rewards.assoc, ref.rewards.assoc)
        else:
            sim.set_state(saved)
        assert torch.equal(before, kept)  # never written into
        assert torch.equal(sim.joint_index(), J.joint_index(sim.index, sim.n_cells))
        assert torch.equal(sim.agent_observations(), sim.observations.of_cells(sim.index))
