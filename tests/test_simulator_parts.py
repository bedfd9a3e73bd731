"""The simulator's parts held together: the joint-index cache, the gain path, the tables."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepnoma import actions as J
from deepnoma import physics
from deepnoma.config import load_config
from deepnoma.envs import NomaSimulator, draw_user_sequence
from deepnoma.oracles import central_rewards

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


# ----------------------------------------------------------------------------- the gain path
class Bumpy(physics.ChannelParams):
    """A mean gain that rises again from 2 cells away: the nearest UAV is not the best."""

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        base = physics.gain_of_distance(d2_cells, self, torch.float64)
        return (base * (1 + 10.0 * (d2_cells >= 4))).to(dtype)


def _with_channel(preset: str, channel: physics.ChannelParams, *overrides: str):
    sc = load_config(preset, list(overrides)).scenario
    return sc.model_copy(update={"channel": channel})


@pytest.mark.parametrize(
    ("preset", "overrides", "kind", "deterministic", "serving"),
    [
        ("paper_2uav", [], "keyed", True, "slot_gains"),
        ("paper_2uav_los", [], "keyed", True, "slot_gains"),
        ("tiny_2uav", ["scenario.channel.association=highest_mean_gain"], "keyed", True, "keys"),
        ("tiny_2uav", ["scenario.channel.fading=rayleigh"], "float", False, "slot_gains"),
        (
            "tiny_2uav",
            ["scenario.channel.fading=rician", "scenario.channel.rician_k=2.0"],
            "float",
            False,
            "slot_gains",
        ),
        (
            "tiny_2uav",
            ["scenario.channel.fading=rayleigh", "scenario.channel.association=highest_mean_gain"],
            "float",
            False,
            "keys",
        ),
    ],
)
def test_the_path_rule_of_each_kind_of_channel(preset, overrides, kind, deterministic, serving):
    sc = load_config(preset, overrides).scenario
    sim = NomaSimulator(sc, batch_size=3, seed=0)
    rule = sim.path.rule
    assert (rule.kind, rule.deterministic, rule.serving) == (kind, deterministic, serving)
    assert sim.general_gains == (kind == "float")
    lanes = {"none": 0, "rayleigh": 1, "rician": 2}[sc.channel.fading]
    assert sim.extra_words == sc.n_uavs * sim.user_cells.shape[0] * lanes
    if not deterministic:
        with pytest.raises(ValueError, match="not a function of the placement"):
            sim.path.association(sim.index)


@pytest.mark.parametrize("association", ["highest_gain", "highest_mean_gain"])
@pytest.mark.parametrize("fading", ["none", "rayleigh"])
def test_a_gain_that_does_not_fall_takes_the_float_path_with_its_own_serving_rule(
    association, fading
):
    channel = Bumpy(fading=fading, association=association)
    rule = physics.choose_path(channel, 100)
    assert not rule.monotone and rule.kind == "float"
    assert rule.deterministic == (fading == "none")
    assert rule.serving == ("slot_gains" if association == "highest_gain" else "mean_gains")
    assert rule.mean().deterministic and not rule.mean().keyed
    sim = NomaSimulator(_with_channel("tiny_2uav", channel), batch_size=4, seed=1)
    out = sim.step(torch.zeros(4, 2, dtype=torch.long))
    mean = sim.path.mean_gains_at(sim.index)
    if association == "highest_mean_gain" or fading == "none":
        expected = torch.where(out.users, mean.argmax(-2), -1)
        assert torch.equal(out.rewards.assoc.long(), expected)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31), st.booleans())
def test_the_oracles_and_the_simulator_read_one_rule_from_one_path(seed, bumpy):
    """``central_rewards`` (the oracles' building block) gives, bit for bit, the centralized
    reward a float64 simulator steps to at the same cells with the same users: on the keyed
    path, and on the float path of a mean gain that does not fall with distance."""
    sc = load_config("tiny_2uav").scenario
    if bumpy:
        sc = sc.model_copy(update={"channel": Bumpy()})
    g = torch.Generator().manual_seed(seed)
    b, t = 6, 5
    sim = NomaSimulator(sc, batch_size=b, dtype=torch.float64, seed=seed)
    assert sim.general_gains == bumpy
    draws = draw_user_sequence(sc, sc.episode_length, batch_size=b, seed=seed)
    sim.replay_users(draws)
    sim.reset()
    for _ in range(t):
        out = sim.step(torch.randint(sc.n_actions, (b, sc.n_uavs), generator=g))
        for row in range(b):
            want = central_rewards(sim, sim.index[row : row + 1], out.users[row : row + 1])
            assert want.item() == out.rewards.central[row].item()


@pytest.mark.parametrize("channel", ["free_space", "bumpy"])
def test_the_placement_tables_are_the_association_of_every_placement(channel):
    sc = load_config("tiny_2uav").scenario
    if channel == "bumpy":
        sc = sc.model_copy(update={"channel": Bumpy()})
    path = NomaSimulator(sc, batch_size=1).path
    states = J.joint_states(path.n_cells, path.n_uavs)
    nearest, gain = path.placement_tables(states)
    assert nearest.shape == gain.shape == (states.shape[0], path.user_cells.shape[0])
    assert nearest.dtype == torch.int8
    want_nearest, want_gain = path.association(states)
    assert torch.equal(nearest.long(), want_nearest.long()) and torch.equal(gain, want_gain)
    # A row is eq. (9) of its placement: the UAV of highest mean gain, ties to the lowest.
    mean = path.mean_gains_at(states)  # [S, N, C]
    assert torch.equal(nearest.long(), mean.argmax(-2))
    assert torch.equal(gain, mean.amax(-2))


def test_a_path_in_float64_shares_the_keys_and_remakes_the_gains():
    sim = NomaSimulator(_with_channel("tiny_2uav", Bumpy()), batch_size=2)
    wide = sim.path.with_dtype(torch.float64)
    assert sim.path.with_dtype(torch.float32) is sim.path
    index = torch.tensor([[0, 3], [5, 5]])
    assert torch.equal(wide.keys_at(index), sim.path.keys_at(index))
    assert torch.equal(wide.lut, physics.gain_lut(wide.max_d2, sim.params, torch.float64))
    assert wide.mean_gains_at(index).dtype == torch.float64
    assert torch.equal(wide.mean_gains_at(index).float(), sim.path.mean_gains_at(index))


def test_rewards_of_a_gain_that_does_not_fall_go_to_the_highest_gain():
    # Not to the nearest UAV: physics.rewards asks the rule too.
    params = Bumpy()
    cells = torch.tensor([[[1, 1], [4, 1]]])
    users = torch.zeros(1, 6, 1, dtype=torch.bool)
    users[0, 2, 0] = True  # cell (3, 1): 2 cells from UAV 0 (boosted), 1 from UAV 1
    out = physics.rewards(cells, users, params, torch.float64)
    assert out.assoc[0, 2, 0] == 0
    gain = float(params.mean_gain(torch.tensor(4), torch.float64))
    want = physics.rate_of_gain(torch.tensor(gain, dtype=torch.float64), params)
    assert out.rate[0, 0].item() == want.item()


@given(st.integers(1, 30), st.integers(0, 2**31), st.sampled_from([torch.float32, torch.float64]))
def test_the_two_uav_shortcuts_give_the_general_values(rows, seed, dtype):
    g = torch.Generator().manual_seed(seed)
    rate = torch.rand(rows, 2, generator=g, dtype=torch.float64).to(dtype) * 30
    assert torch.equal(physics._sum_rate(rate), rate.sum(-1))
    cells = torch.randint(0, 3, (rows, 2), generator=g)
    shared, collision = physics._shared_and_collision(cells)
    assert torch.equal(shared, (cells[:, :1] == cells[:, 1:]).expand(rows, 2))
    assert torch.equal(collision, shared.any(-1))
