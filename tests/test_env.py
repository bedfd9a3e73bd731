import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from deepnoma import grid, physics
from deepnoma.config import load_config
from deepnoma.envs import NomaSimulator, UavNomaEnv, draw_user_sequence
from deepnoma.envs.streams import mix64
from deepnoma.errors import CheckpointError, ConfigError
from deepnoma.policies import MaskedRandomPolicy


@pytest.mark.parametrize(("preset", "n"), [("tiny_1uav", 1), ("paper_2uav", 2), ("n4_uav", 4)])
@pytest.mark.parametrize("b", [1, 8])
def test_check_env_specs(preset, n, b):
    env = UavNomaEnv(preset, batch_size=b, seed=1)
    assert env.sim.n_uavs == n
    check_env_specs(env)


def test_hover_adds_a_fifth_action():
    s = load_config("paper_2uav", ["scenario.hover=true"]).scenario
    env = UavNomaEnv(s, batch_size=2)
    check_env_specs(env)
    assert env.action_spec["agents", "action"].space.n == 5
    td = env.reset()
    td["agents", "action"] = torch.full((2, 2), grid.HOVER)
    out = env.step(td)["next"]
    assert torch.equal(out["agents", "info", "position"], td["agents", "info", "position"])


def rollout(env, steps, seed=0):
    return env.rollout(steps, MaskedRandomPolicy(seed), break_when_any_done=False)


def test_rewards_come_from_physics_at_the_new_positions():
    env = UavNomaEnv("paper_2uav", batch_size=4, seed=3, dtype=torch.float64)
    td = rollout(env, 30)
    nxt = td["next"]
    users = torch.zeros(4, 30, 20 * 10, dtype=torch.bool)
    users[..., env.sim.user_index] = nxt["users"]
    ref = physics.rewards(
        nxt["agents", "info", "position"], users.view(4, 30, 20, 10), env.sim.params, torch.float64
    )
    assert torch.allclose(nxt["reward"].squeeze(-1), ref.central, rtol=1e-12)
    assert torch.allclose(nxt["agents", "reward"].squeeze(-1), ref.per_uav, rtol=1e-12)
    assert torch.equal(nxt["assoc"], ref.assoc.view(4, 30, -1)[..., env.sim.user_index])


def test_moves_follow_the_action_and_masks_match_the_grid():
    env = UavNomaEnv("paper_2uav", batch_size=1, start_cells=[[1, 1], [20, 10]])
    td = env.reset()
    assert td["agents", "action_mask"][0].tolist() == [
        [False, True, True, False],  # at (1, 1): no left, no down
        [True, False, False, True],  # at (20, 10): no up, no right
    ]
    td["agents", "action"] = torch.tensor([[grid.UP, grid.LEFT]])
    out = env.step(td)["next"]
    assert out["agents", "info", "position"][0].tolist() == [[1, 2], [19, 10]]
    assert out["agents", "info", "cell_index"][0].tolist() == [1, 18 * 10 + 9]
    assert not out["agents", "info", "invalid_move"].any()


def test_masked_move_stays_and_is_counted():
    env = UavNomaEnv("paper_2uav", batch_size=2, start_cells=[[1, 1], [20, 10]])
    td = env.reset()
    td["agents", "action"] = torch.tensor([[grid.LEFT, grid.LEFT], [grid.RIGHT, grid.UP]])
    out = env.step(td)["next"]
    assert out["agents", "info", "position"].tolist() == [[[1, 1], [19, 10]], [[2, 1], [20, 10]]]
    assert out["agents", "info", "invalid_move"].tolist() == [[True, False], [False, True]]


def test_strict_mode_names_row_and_uav():
    env = UavNomaEnv("paper_2uav", batch_size=2, strict=True, start_cells=[[1, 1], [20, 10]])
    td = env.reset()
    td["agents", "action"] = torch.tensor([[grid.UP, grid.LEFT], [grid.UP, grid.RIGHT]])
    with pytest.raises(ValueError, match=r"batch row 1, UAV 1 at cell \(20, 10\)"):
        env.step(td)


def test_random_start_cells_are_distinct_and_cover_the_grid():
    env = UavNomaEnv("small_2uav", batch_size=512, seed=0)
    td = env.reset()
    cells = td["agents", "info", "cell_index"]
    assert (cells[:, 0] != cells[:, 1]).all()
    assert set(cells.flatten().tolist()) == set(range(18))


def test_users_are_drawn_each_slot_with_their_probability():
    env = UavNomaEnv("small_2uav", batch_size=256, seed=0)
    td = rollout(env, 200)
    users = td["next", "users"].float()  # [B, T, C] for cells (1, 2) p=0.9 and (5, 2) p=0.6
    freq = users.mean((0, 1))
    assert freq.tolist() == pytest.approx([0.9, 0.6], abs=0.01)
    # Independent across slots: the lag-1 correlation is ~0.
    u = users[..., 0]
    corr = ((u[:, 1:] - 0.9) * (u[:, :-1] - 0.9)).mean() / (0.9 * 0.1)
    assert abs(corr.item()) < 0.02


def test_episodes_end_by_truncation_only():
    env = UavNomaEnv("small_2uav", batch_size=3, seed=0)
    td = rollout(env, 45)
    nxt = td["next"]
    assert not nxt["terminated"].any()
    done_at = torch.nonzero(nxt["truncated"][0, :, 0]).flatten().tolist()
    assert done_at == [19, 39]
    assert torch.equal(nxt["done"], nxt["truncated"])
    # After the auto-reset the slot counter starts again.
    assert td["slot"][0, 20].item() == 0 and td["slot"][0, 21].item() == 1


def test_same_seed_same_rollout_over_episodes_and_different_seed_differs():
    a = rollout(UavNomaEnv("paper_2uav", batch_size=4, seed=11), 130, seed=5)
    b = rollout(UavNomaEnv("paper_2uav", batch_size=4, seed=11), 130, seed=5)
    c = rollout(UavNomaEnv("paper_2uav", batch_size=4, seed=12), 130, seed=5)
    assert (a == b).all()
    assert not torch.equal(a["next", "users"], c["next", "users"])


def test_env_never_touches_global_rngs():
    import random

    import numpy as np

    torch.manual_seed(123)
    before = (torch.get_rng_state(), np.random.get_state()[1].copy(), random.getstate())
    env = UavNomaEnv("paper_2uav", batch_size=8, seed=1)
    env.set_seed(7)
    rollout(env, 100)
    assert torch.equal(torch.get_rng_state(), before[0])
    assert (np.random.get_state()[1] == before[1]).all()
    assert random.getstate() == before[2]


def test_state_dict_round_trip_continues_identically():
    env = UavNomaEnv("paper_2uav", batch_size=4, seed=2)
    policy = MaskedRandomPolicy(1)
    td = env.rollout(17, policy, break_when_any_done=False)
    saved = env.state_dict()
    cont = env.rollout(
        50,
        MaskedRandomPolicy(9),
        auto_reset=False,
        tensordict=td[:, -1]["next"].exclude("reward", ("agents", "reward")),
        break_when_any_done=False,
    )
    other = UavNomaEnv("paper_2uav", batch_size=4, seed=99)
    other.load_state_dict(saved)
    again = other.rollout(
        50,
        MaskedRandomPolicy(9),
        auto_reset=False,
        tensordict=td[:, -1]["next"].exclude("reward", ("agents", "reward")),
        break_when_any_done=False,
    )
    assert (cont == again).all()


def test_replayed_draws_give_common_random_numbers():
    s = load_config("paper_2uav").scenario
    draws = draw_user_sequence(s, 40, seed=4)
    assert draws.shape == (40, 30)
    envs = [UavNomaEnv(s, batch_size=2, seed=k, start_cells=s.test_start) for k in (0, 1)]
    outs = []
    for env in envs:
        env.replay_users(draws)
        outs.append(rollout(env, 40))
    assert torch.equal(outs[0]["next", "users"][0], draws)
    assert torch.equal(outs[1]["next", "users"][1], draws)
    assert torch.equal(outs[0]["next", "reward"], outs[1]["next", "reward"])
    with pytest.raises(ValueError, match="fewer than episode_length=40"):
        envs[0].replay_users(draws[:10])


def test_collector_with_masked_random_policy_never_picks_a_masked_move():
    env = UavNomaEnv("paper_2uav", batch_size=16, seed=0)
    collector = Collector(
        env,
        MaskedRandomPolicy(0),
        frames_per_batch=16 * 50,
        total_frames=16 * 150,
        auto_register_policy_transforms=False,
    )
    n = 0
    for batch in collector:
        assert batch.batch_size == (16, 50)
        assert not batch["next", "agents", "info", "invalid_move"].any()
        chosen = batch["agents", "action_mask"].gather(-1, batch["agents", "action"].unsqueeze(-1))
        assert chosen.all()
        n += batch.numel()
    collector.shutdown()
    assert n == 16 * 150


def test_joint_index_encodes_both_cells():
    env = UavNomaEnv("paper_2uav", batch_size=1, start_cells=[[5, 5], [15, 5]])
    td = env.reset()
    assert td["joint_index"].item() == 44 * 200 + 144
    assert (
        "joint_index"
        not in UavNomaEnv(
            load_config(
                "paper_2uav",
                [
                    "scenario.grid.nx=32",
                    "scenario.grid.ny=32",
                    "scenario.n_uavs=7",
                    "scenario.test_start=null",
                ],
            ).scenario
        ).observation_spec.keys()
    )


def test_float64_on_request():
    env = UavNomaEnv("paper_2uav", batch_size=2, dtype=torch.float64)
    td = rollout(env, 3)
    assert td["next", "reward"].dtype == torch.float64
    check_env_specs(env)


def test_reset_mask_resets_only_selected_rows():
    env = UavNomaEnv("paper_2uav", batch_size=3, seed=0)
    td = rollout(env, 5)[:, -1]["next"]
    before = td["agents", "info", "cell_index"].clone()
    td["_reset"] = torch.tensor([[True], [False], [False]])
    out = env.reset(td)
    assert torch.equal(out["agents", "info", "cell_index"][1:], before[1:])
    assert out["slot"].tolist() == [0, 5, 5]


@pytest.mark.parametrize(
    ("cells", "match"),
    [
        ([[1, 11], [2, 2]], r"start_cells\[0\]=\[1, 11\] is off the 1-based 20x10 grid"),
        ([[3, 3], [3, 3]], "puts two UAVs in one cell"),
        ([[3, 3]], r"must be \[2, 2\]"),
    ],
)
def test_bad_start_cells_are_rejected(cells, match):
    with pytest.raises(ValueError, match=match):
        UavNomaEnv("paper_2uav", start_cells=cells)


@pytest.mark.parametrize("n_actions", [4, 5])
def test_masked_random_policy_is_uniform_over_allowed_moves(n_actions):
    from tensordict import TensorDict

    patterns = torch.tensor([[1, 1, 0, 0, 1], [0, 1, 1, 1, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    mask = patterns[:, :n_actions].unsqueeze(0).expand(20_000, 3, n_actions)
    td = TensorDict({("agents", "action_mask"): mask}, batch_size=[20_000])
    action = MaskedRandomPolicy(0)(td)["agents", "action"]
    for row in range(3):
        allowed = torch.nonzero(mask[0, row]).flatten()
        freq = torch.bincount(action[:, row], minlength=n_actions).float() / 20_000
        assert set(torch.nonzero(freq).flatten().tolist()) == set(allowed.tolist())
        assert freq[allowed].tolist() == pytest.approx([1 / len(allowed)] * len(allowed), abs=0.015)


def test_next_observation_of_a_truncated_step_is_not_overwritten_by_the_reset():
    env = UavNomaEnv("small_2uav", batch_size=4, seed=0)
    collector = Collector(
        env,
        MaskedRandomPolicy(0),
        frames_per_batch=4 * 45,
        total_frames=4 * 45,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(collector))
    collector.shutdown()
    nxt = batch["next"]
    cells = grid.cell_from_index(nxt["agents", "info", "cell_index"], env.sim.ny)
    assert torch.equal(cells, nxt["agents", "info", "position"])
    assert nxt["slot"][:, 19].tolist() == [20] * 4  # the truncated step, not the reset's 0
    moved = (batch["agents", "info", "position"] - nxt["agents", "info", "position"]).abs().sum(-1)
    assert (moved <= 1).all()  # every transition is one move (or a masked stay)


# ---------------------------------------------------------------------- seeding layouts
def _sim_signature(preset, overrides, seeding):
    """Starts, three slots of users and a partial restart of a B = 3 simulator seeded 5."""
    s = load_config(preset, overrides).scenario
    sim = NomaSimulator(s, 3, seed=5, **({} if seeding is None else {"seeding": seeding}))
    out = {"start": sim.index.tolist(), "users": []}
    for _ in range(3):
        out["users"].append(sim.step(torch.zeros(3, s.n_uavs, dtype=torch.long)).users.tolist())
    sim.reset(torch.tensor([True, False, True]))
    out["restart"] = sim.index.tolist()
    return out


@pytest.mark.parametrize("seeding", [None, "shared"])
def test_shared_seeding_is_the_default_and_draws_what_it_always_drew(seeding):
    # Recorded from the simulator before the per-copy layout existed: rejection-sampled starts
    # (small_2uav, 2 UAVs on 18 cells) and permutation starts (3 UAVs on 25 cells).
    t, f = True, False
    assert _sim_signature("small_2uav", [], seeding) == {
        "start": [[17, 12], [7, 3], [8, 16]],
        "users": [
            [[t, f], [t, t], [t, f]],
            [[t, f], [f, t], [t, t]],
            [[t, t], [t, t], [t, f]],
        ],
        "restart": [[8, 7], [1, 0], [1, 3]],
    }
    three = ["scenario.n_uavs=3", "scenario.test_start=null"]
    got = _sim_signature("tiny_2uav", three, seeding)
    assert got["start"] == [[8, 22, 18], [7, 17, 12], [14, 19, 7]]
    assert got["restart"] == [[19, 8, 23], [2, 2, 2], [19, 16, 22]]


def _own_state_rollout(sim, steps):
    """Step with actions and extra resets that depend on each copy's own state only."""
    starts, users = [sim.index.clone()], []
    for t in range(steps):
        action = (sim.index + sim.slot.unsqueeze(-1)) % sim.n_actions
        users.append(sim.step(action).users)
        rows = sim.slot >= sim.episode_length
        if t % 7 == 3:
            rows = rows | (sim.index[:, 0] % 3 == 1)  # partial resets that differ by copy
        sim.reset(rows)
        starts.append(sim.index.clone())
    return torch.stack(starts, 1), torch.stack(users, 1)


@pytest.mark.parametrize(
    ("preset", "overrides"),
    [
        ("small_2uav", []),  # rejection-sampled starts, with repeats on 18 cells
        ("tiny_2uav", ["scenario.n_uavs=3", "scenario.test_start=null"]),  # permutation starts
    ],
)
def test_per_copy_seeding_copy_b_is_the_one_copy_sim_seeded_with_its_seed(preset, overrides):
    s = load_config(preset, overrides).scenario
    big = NomaSimulator(s, 8, seed=5, seeding="per_copy")
    assert big.copy_seeds[0].item() == 5  # row 0 is the B = 1 simulator with the same seed
    assert len(set(big.copy_seeds.tolist())) == 8
    starts, users = _own_state_rollout(big, 50)
    assert len({tuple(row.flatten().tolist()) for row in starts}) == 8  # the copies differ
    for b in range(8):
        one = NomaSimulator(s, 1, seed=int(big.copy_seeds[b]), seeding="per_copy")
        one_starts, one_users = _own_state_rollout(one, 50)
        assert torch.equal(one_starts[0], starts[b]), b
        assert torch.equal(one_users[0], users[b]), b


@pytest.mark.parametrize(
    ("preset", "overrides"),
    [
        ("small_2uav", []),  # rejection-sampled starts, with repeats on 18 cells
        ("tiny_2uav", ["scenario.n_uavs=3", "scenario.test_start=null"]),  # permutation starts
        # Moving users and fading: a slot's words beyond the users, from the same streams.
        (
            "small_2uav",
            [
                "scenario.users.model=moving",
                "scenario.channel.fading=rician",
                "scenario.channel.rician_k=3",
            ],
        ),
    ],
)
def test_shared_blocks_are_the_simulators_seeded_with_their_seeds(preset, overrides):
    s = load_config(preset, overrides).scenario
    seeds, b = [11, 4, 2**40 + 7], 3
    big = NomaSimulator(s, len(seeds) * b, seed=123)
    big.set_block_seeds(seeds)
    starts, users = _own_state_rollout(big, 50)
    saved = big.get_state()
    after = _own_state_rollout(big, 9)
    for k, seed in enumerate(seeds):
        one = NomaSimulator(s, b, seed=seed)
        one_starts, one_users = _own_state_rollout(one, 50)
        rows = slice(k * b, (k + 1) * b)
        assert torch.equal(one_starts, starts[rows]), k
        assert torch.equal(one_users, users[rows]), k
    assert not torch.equal(starts[:b], starts[b : 2 * b])  # the blocks differ
    # The state holds every block's generator: a restored simulator goes on as the original,
    # and one reseeded draws from its one generator again.
    other = NomaSimulator(s, len(seeds) * b, seed=0)
    other.set_state(saved)
    assert all(torch.equal(x, y) for x, y in zip(_own_state_rollout(other, 9), after, strict=True))
    other.seed(123)
    assert other.block_generators is None and "block_generators" not in other.get_state()


def test_shared_blocks_refuse_what_they_cannot_be():
    s = load_config("small_2uav").scenario
    with pytest.raises(ValueError, match="3 blocks do not divide 4 copies"):
        NomaSimulator(s, 4).set_block_seeds([1, 2, 3])
    with pytest.raises(ConfigError, match="seeding='shared'; per copy, use set_copy_seeds"):
        NomaSimulator(s, 4, seeding="per_copy").set_block_seeds([1, 2])


def test_per_copy_env_rows_equal_one_copy_envs_through_torchrl():
    def policy(td):
        cells = td["agents", "info", "cell_index"]
        td["agents", "action"] = (cells + td["slot"].unsqueeze(-1)) % 4
        return td

    big = UavNomaEnv("small_2uav", batch_size=4, seed=9, seeding="per_copy")
    ref = big.rollout(45, policy, break_when_any_done=False)  # two auto-resets per row
    for b in (0, 3):
        one = UavNomaEnv(
            "small_2uav", batch_size=1, seed=int(big.sim.copy_seeds[b]), seeding="per_copy"
        )
        got = one.rollout(45, policy, break_when_any_done=False)
        assert (got[0] == ref[b]).all(), b


def test_per_copy_draws_have_their_probability_and_uniform_distinct_starts():
    env = UavNomaEnv("small_2uav", batch_size=256, seed=0, seeding="per_copy")
    td = rollout(env, 200)
    users = td["next", "users"].float()  # cells (1, 2) p=0.9 and (5, 2) p=0.6
    assert users.mean((0, 1)).tolist() == pytest.approx([0.9, 0.6], abs=0.01)
    u = users[..., 0]
    corr = ((u[:, 1:] - 0.9) * (u[:, :-1] - 0.9)).mean() / (0.9 * 0.1)
    assert abs(corr.item()) < 0.02
    sim = NomaSimulator(load_config("small_2uav").scenario, 30_600, seed=1, seeding="per_copy")
    cells = sim.index
    assert (cells[:, 0] != cells[:, 1]).all()
    pairs = torch.bincount(cells[:, 0] * 18 + cells[:, 1], minlength=18 * 18).view(18, 18)
    assert (pairs.diagonal() == 0).all()
    off = pairs[~torch.eye(18, dtype=torch.bool)].float()  # 306 ordered pairs, 100 each
    assert off.min() > 55 and off.max() < 150 and off.std() < 15


def test_per_copy_state_round_trip_and_refusal_across_layouts():
    env = UavNomaEnv("small_2uav", batch_size=4, seed=2, seeding="per_copy")
    td = rollout(env, 17)[:, -1]["next"].exclude("reward", ("agents", "reward"))
    saved = env.state_dict()
    kwargs = {"auto_reset": False, "tensordict": td, "break_when_any_done": False}
    cont = env.rollout(50, MaskedRandomPolicy(9), **kwargs)
    other = UavNomaEnv("small_2uav", batch_size=4, seed=99, seeding="per_copy")
    other.load_state_dict(saved)
    assert (other.rollout(50, MaskedRandomPolicy(9), **kwargs) == cont).all()
    shared = UavNomaEnv("small_2uav", batch_size=4, seed=2)
    with pytest.raises(CheckpointError, match=r"saved with seeding='per_copy'.*seeding='shared'"):
        shared.load_state_dict(saved)


def test_per_copy_reseeding_restarts_the_streams():
    s = load_config("small_2uav").scenario
    a = NomaSimulator(s, 2, seed=3, seeding="per_copy")
    first = _own_state_rollout(a, 25)
    a.seed(3)
    a.reset()
    again = _own_state_rollout(a, 25)
    assert all(torch.equal(x, y) for x, y in zip(first, again, strict=True))


def test_mix64_is_splitmix64_with_unsigned_wrapping():
    def reference(z: int) -> int:
        m = 2**64 - 1
        z &= m
        z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9 & m
        z = (z ^ (z >> 27)) * 0x94D049BB133111EB & m
        z ^= z >> 31
        return z - 2**64 if z >= 2**63 else z

    values = [0, 1, -1, 2**63 - 1, -(2**63), 123_456_789, -987_654_321_012]
    assert mix64(torch.tensor(values)).tolist() == [reference(v) for v in values]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"seeding": "per_env"}, "seeding='per_env' is not a seeding layout: use 'shared'"),
        ({"seeding": "per_copy", "seed": -1}, r"seed=-1 is out of range: give a whole number"),
    ],
)
def test_bad_seeding_arguments_are_config_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        UavNomaEnv("small_2uav", batch_size=2, **kwargs)


def test_per_uav_extras_live_in_an_info_sub_group():
    env = UavNomaEnv("tiny_2uav", batch_size=2)
    agents = env.observation_spec["agents"]
    # Only the observation (and the mask) beside "info": what a multi-agent model should read.
    assert set(agents.keys()) == {"observation", "action_mask", "info"}
    assert set(agents["info"].keys()) == {"cell_index", "position", "rate", "invalid_move"}
    assert agents["info"].shape == (2, 2)
    td = env.rollout(3, MaskedRandomPolicy(0))
    assert td["next", "agents", "info", "rate"].shape == (2, 3, 2)
    cells = grid.cell_from_index(td["agents", "info", "cell_index"], env.sim.ny)
    assert torch.equal(cells, td["agents", "info", "position"])


@pytest.mark.parametrize("seeding", ["shared", "per_copy"])
def test_inactive_rows_stay_put_and_keep_their_streams(seeding):
    scenario = load_config("small_2uav").scenario
    sim = NomaSimulator(
        scenario, 3, seed=5, seeding=seeding, strict=True, start_cells=[[1, 1], [6, 3]]
    )
    full = NomaSimulator(scenario, 3, seed=5, seeding=seeding, start_cells=[[1, 1], [6, 3]])
    active = torch.tensor([True, False, True])
    # Row 1's masked move (left from x = 1) is not refused: the row does not take the slot.
    action = torch.tensor([[grid.RIGHT, grid.LEFT], [grid.LEFT, grid.LEFT], [grid.UP, grid.DOWN]])
    out = sim.step(action, active=active)
    ref = full.step(action.masked_fill(~active.unsqueeze(-1), grid.RIGHT))
    assert sim.index[1].tolist() == full.start_index.tolist() and sim.slot.tolist() == [1, 0, 1]
    assert torch.equal(sim.index[active], full.index[active])
    assert torch.equal(out.rewards.central[active], ref.rewards.central[active])
    assert not out.invalid[1].any()
    if seeding == "per_copy":
        assert sim.streams.draws.tolist() == [1, 0, 1]  # row 1 keeps its stream for its next slot
    # Replayed draws: a row standing at the end of the sequence may sit a slot out.
    draws = draw_user_sequence(scenario, scenario.episode_length, seed=0)
    sim.replay_users(draws)
    sim.slot = torch.tensor([3, scenario.episode_length, 3])
    sim.step(torch.tensor([[grid.UP, grid.DOWN]] * 3), active=active)
    assert sim.slot.tolist() == [4, scenario.episode_length, 4]


@pytest.mark.parametrize("batch", [6, 64])
@pytest.mark.parametrize("preset", ["tiny_1uav", "paper_2uav", "n4_uav"])
def test_observation_and_state_are_the_normalized_positions(preset, batch):
    """Observation and state equal the per-key recipe: gathered per cell, or by joint state.

    From 64 copies, scenarios with few joint states gather every UAV's observation from a
    table by joint state and read the state off it; n4_uav's joint states are too many.
    """
    env = UavNomaEnv(preset, batch_size=batch, seed=4)
    assert env.sim.observations.tabulated == (batch == 64 and preset != "n4_uav")
    td = rollout(env, 2 * env.sim.episode_length + 1)
    for part in (td, td["next"]):
        pos = part["agents", "info", "position"]  # [B, T, N, 2] 1-based
        b, t, n, _ = pos.shape
        scale = torch.tensor([env.sim.nx, env.sim.ny], dtype=torch.float32)
        own = (pos - 1).float() / (scale - 1).clamp(min=1)
        obs = torch.zeros(b, t, n, 2 + 3 * n)
        obs[..., :2] = own
        obs[..., 2 : 2 + 2 * n] = own.reshape(b, t, 1, 2 * n)
        obs[..., 2 + 2 * n :] = torch.eye(n)
        got = part["agents", "observation"]
        assert torch.equal(got.view(torch.int32), obs.view(torch.int32))
        assert torch.equal(
            part["state"].view(torch.int32), own.reshape(b, t, 2 * n).view(torch.int32)
        )
        assert torch.equal(
            env.sim.global_state(), env.sim.normalized_positions().reshape(batch, -1)
        )
    assert (env.sim.observations.table is not None) == env.sim.observations.tabulated


def test_the_joint_index_follows_the_cells_wherever_they_change():
    # The current cells' joint index is made once after they change and kept for the
    # association, the emitted key and the observation table; every change of the cells (a new
    # tensor assigned, some rows reset or stepped, a restored state) must remake it.
    sim = NomaSimulator(load_config("paper_2uav").scenario, batch_size=64, seed=1)
    first = sim.joint_index()
    assert sim.joint_index() is first  # kept while the cells stay
    cells = sim.index.clone()
    cells[0] = torch.tensor([5, 17])
    sim.index = cells
    assert sim.joint_index()[0] == 5 * sim.n_cells + 17
    assert torch.equal(sim.joint_states()[sim.joint_index()], sim.index)
    seen = sim.agent_observations()
    assert torch.equal(seen, sim.observations.of_cells(sim.index))
    sim.step(torch.zeros(64, 2, dtype=torch.long))
    assert torch.equal(sim.joint_states()[sim.joint_index()], sim.index)


@given(st.integers(1, 40), st.integers(0, 3), st.integers(0, 1000))
def test_four_move_masks_read_as_words_give_the_summed_bit_patterns(rows, skip, seed):
    # Four moves' bit patterns come from one multiplication of each row's int32 word; rows
    # that do not start on a word boundary (or are not contiguous) take the sum instead.
    from deepnoma.policies import _bit_pattern

    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(rows + skip, 4, generator=g) < 0.5
    weights = 1 << torch.arange(4, dtype=torch.int32)
    shifted = mask.view(-1)[skip : skip + 4 * (rows - 1)].view(-1, 4)  # offset not a word
    strided = torch.cat([mask, mask], dim=1)[:, :4]  # rows 8 bytes apart
    for part in (mask[skip:], shifted, strided):
        expected = (part.to(torch.int32) * weights).sum(-1)
        assert torch.equal(_bit_pattern(part, weights).long(), expected.long())


@pytest.mark.parametrize("a", [1, 2, 4, 5, 9, 16])
def test_wide_masks_sample_the_entry_the_table_would(a):
    """The counting path picks exactly the table's entry from the same uniform number."""
    from deepnoma.policies import _pick_by_count, sample_masked

    g = torch.Generator().manual_seed(a)
    mask = torch.rand(4000, a, generator=g) < 0.6
    mask[:5] = False  # rows with nothing allowed give 0
    table = sample_masked(mask, torch.Generator().manual_seed(7))
    counted = _pick_by_count(mask, torch.rand(4000, generator=torch.Generator().manual_seed(7)))
    assert torch.equal(table, counted)
    assert (table[:5] == 0).all()


def test_a_joint_action_of_four_uavs_is_sampled_uniformly_among_the_allowed():
    """256 joint actions (dqn on n4_uav): above the table's width, still uniform and masked."""
    from deepnoma.policies import TABLE_MAX_ACTIONS, sample_masked

    mask = torch.zeros(20000, 256, dtype=torch.bool)
    allowed = torch.tensor([3, 77, 200, 255])
    mask[:, allowed] = True
    assert mask.shape[-1] > TABLE_MAX_ACTIONS
    picks = sample_masked(mask, torch.Generator().manual_seed(0))
    assert set(picks.unique().tolist()) == set(allowed.tolist())
    share = torch.bincount(picks, minlength=256)[allowed].double() / picks.numel()
    assert torch.allclose(share, torch.full((4,), 0.25, dtype=torch.float64), atol=0.02)


@pytest.mark.parametrize(
    ("preset", "overrides"),
    [
        ("paper_2uav", []),
        ("small_2uav", ["scenario.hover=true"]),
        ("tiny_1uav", []),
        ("paper_2uav_daily", []),
    ],
)
def test_association_tables_give_the_keys_results_bit_for_bit(preset, overrides):
    # A large batch gathers eq. (9)'s serving UAV and gain from tables of every placement;
    # the same simulator without them computes both from the association keys per slot.
    sc = load_config(preset, overrides).scenario
    pair = [NomaSimulator(sc, batch_size=64, seed=9) for _ in range(2)]
    assert pair[0]._tabulate
    pair[1]._tabulate = False
    g = torch.Generator().manual_seed(0)
    for _ in range(2 * sc.episode_length):
        a = torch.randint(sc.n_actions, (64, sc.n_uavs), generator=g)
        tabled, keyed = (sim.step(a) for sim in pair)
        for field in ("central", "per_uav", "rate", "assoc", "shared"):
            x, y = getattr(tabled.rewards, field), getattr(keyed.rewards, field)
            assert x.dtype == y.dtype and torch.equal(x, y), field
        for sim, out in zip(pair, (tabled, keyed), strict=True):
            if out.truncated.any():
                sim.reset(out.truncated)
    assert pair[0]._placed is not None and pair[1]._placed is None
