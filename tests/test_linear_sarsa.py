"""Centralized linear semi-gradient Sarsa: features, one update by hand, learning, resume, CLI."""

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from deepnoma import grid
from deepnoma.actions import (
    joint_action_mask,
    joint_actions,
)
from deepnoma.agents import AGENTS, LinearSarsa, make_agent
from deepnoma.agents.linear_sarsa import StateFeatures, repeat_aware_increments
from deepnoma.config import ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles import oracle_static, oracle_vi
from deepnoma.schedules import epsilon_at
from deepnoma.test_scenario import run_test
from deepnoma.training.run_dir import RunDir
from deepnoma.training.trainer import RunInterrupted, Trainer, run_seeds

ROOT = Path(__file__).resolve().parents[1]


def flat(x, y, ny):
    return (x - 1) * ny + (y - 1)


# ----------------------------------------------------------------------------- features
def test_onehot_features_are_the_documented_indices():
    f = StateFeatures(5, 5, 2, "onehot", relative_clip=2)
    # Cells: 2 x 25, one pair block of 5 x 5 offsets from 50, bias 75.
    assert (f.n_features, f.n_active, f.pair_base, f.bias) == (76, 4, 50, 75)
    # UAV 0 at (1, 1) -> 0; UAV 1 at (2, 3) -> 25 + 7; offset (1, 2) -> 50 + (1+2)*5 + (2+2).
    cells = torch.tensor([[flat(1, 1, 5), flat(2, 3, 5)]])
    assert f.active(cells).tolist() == [[0, 32, 69, 75]]
    # Offsets are clipped to [-2, 2]: (5, 5) - (1, 1) = (4, 4) -> (2, 2) -> 50 + 24.
    cells = torch.tensor([[flat(1, 1, 5), flat(5, 5, 5)], [flat(5, 5, 5), flat(1, 1, 5)]])
    assert f.active(cells).tolist() == [[0, 49, 74, 75], [24, 25, 50, 75]]
    # Three UAVs: pairs (0, 1), (0, 2), (1, 2) in that order, 25 features each.
    f3 = StateFeatures(5, 5, 3, "onehot", relative_clip=2)
    cells = torch.tensor([flat(3, 3, 5), flat(3, 4, 5), flat(2, 3, 5)])
    base = 75
    expected = [12, 25 + 13, 50 + 7]
    expected += [base + (0 + 2) * 5 + (1 + 2), base + 25 + (-1 + 2) * 5 + 2]
    expected += [base + 50 + (-1 + 2) * 5 + (-1 + 2), base + 75]
    assert f3.active(cells).tolist() == expected
    # Pair regions of 5-cell squares on 20x10: 4 x 2 = 8 regions, region (x // 5) * 2 + y // 5.
    f = StateFeatures(20, 10, 2, "onehot", relative_clip=2, pair_regions=5)
    assert (f.n_regions, f.region_base, f.bias, f.n_active) == (8, 425, 489, 5)
    # (5, 5) is 0-based (4, 4): region 0; (15, 7) is (14, 6): region 2 * 2 + 1 = 5.
    pair = torch.tensor([flat(5, 5, 10), flat(15, 7, 10)])
    assert f.active(pair).tolist() == [44, 200 + 146, 400 + 4 * 5 + 4, 425 + 0 * 8 + 5, 489]
    # One UAV, or relative_clip=0: no pair block.
    assert StateFeatures(5, 5, 1).active(torch.tensor([flat(2, 4, 5)])).tolist() == [8, 25]
    assert StateFeatures(5, 5, 2, relative_clip=0).active(cells[:2]).tolist() == [12, 38, 50]


def test_tile_features_are_the_documented_indices():
    # Width 2, 2 tilings: shifts (0, 0) and (1, 3 mod 2 = 1); (5 // 2 + 2)^2 = 16 tiles each.
    f = StateFeatures(5, 5, 1, "tiles", tile_width=2, n_tilings=2)
    assert (f.per_uav, f.n_features, f.n_active) == (32, 33, 3)
    # (2, 4) is (1, 3) 0-based: tiling 0 tile (0, 1) -> 1; tiling 1 tile (1, 2) -> 16 + 6.
    assert f.active(torch.tensor([flat(2, 4, 5)])).tolist() == [1, 22, 32]
    # With n_tilings = tile_width every cell of the paper grid has its own set of tiles.
    f = StateFeatures(20, 10, 1, "tiles", tile_width=4, n_tilings=4)
    codes = {tuple(r) for r in f.active(torch.arange(200).unsqueeze(-1)).tolist()}
    assert len(codes) == 200


def test_features_are_distinct_and_in_range_everywhere():
    for kind in ("onehot", "tiles"):
        f = StateFeatures(40, 20, 4, kind)
        cells = torch.randint(0, 800, (500, 4), generator=torch.Generator().manual_seed(0))
        act = f.active(cells)
        assert act.shape == (500, f.n_active)
        assert int(act.min()) >= 0 and int(act.max()) < f.n_features
        assert (act.sort(-1).values.diff(dim=-1) > 0).all()  # no feature counted twice


def test_repeat_aware_increments():
    unique, inc = repeat_aware_increments(
        torch.tensor([4, 2, 4, 4]), torch.tensor([1.0, 3, 2, 6]), 0.5
    )
    assert unique.tolist() == [2, 4]
    # Single: 0.5 * 3. Triple: (1 - 0.5^3) * mean(1, 2, 6).
    assert inc.tolist() == pytest.approx([1.5, 0.875 * 3.0])


# ----------------------------------------------------------------------------- one update
def make_batch(cells, actions, rewards, next_cells, done, nx=6, ny=3):
    """A [B=1, T] batch of the keys the learner reads, with hand-chosen cells, moves, rewards."""
    t, n = len(actions), len(actions[0])
    allowed = grid.move_tables(nx, ny, 4)[1]  # [G, A] moves that stay on the grid

    def index(c):
        return torch.tensor([[[flat(x, y, ny) for x, y in slot] for slot in c]])

    nxt = TensorDict(
        {
            "agents": TensorDict(
                {
                    "info": {"cell_index": index(next_cells)},
                    "action_mask": allowed[index(next_cells)],
                },
                batch_size=(1, t, n),
            ),
            "reward": torch.tensor(rewards, dtype=torch.float64).view(1, t, 1),
            "done": torch.tensor(done).view(1, t, 1),
            "terminated": torch.zeros(1, t, 1, dtype=torch.bool),
        },
        batch_size=(1, t),
    )
    agents = TensorDict(
        {
            "info": {"cell_index": index(cells)},
            "action_mask": allowed[index(cells)],
            "action": torch.tensor([actions]),
        },
        batch_size=(1, t, n),
    )
    return TensorDict({"agents": agents, "next": nxt}, batch_size=(1, t))


@pytest.mark.parametrize("variant", ["differential", "discounted"])
@pytest.mark.parametrize("batch_step", ["repeat_aware", "sum"])
def test_one_batched_update_equals_a_hand_computation(variant, batch_step):
    a = "agents.linear_sarsa"
    cfg = load_config(
        "small_2uav",
        [
            "agent=linear_sarsa",
            f"{a}.variant={variant}",
            f"{a}.batch_step={batch_step}",
            f"{a}.alpha=0.4",
            f"{a}.beta=0.3",
            f"{a}.gamma=0.8",
            f"{a}.dtype=float64",
        ],
    )
    agent = make_agent(cfg, NomaSimulator(cfg.scenario, 1), seed=0)
    # 2 x 18 cells, 25 offsets, 2 x 2 regions (5-cell squares of the 6x3 grid), bias.
    assert isinstance(agent, LinearSarsa) and agent.features.n_features == 2 * 18 + 25 + 4 + 1
    agent.w[0].uniform_(-5, 5, generator=torch.Generator().manual_seed(1))
    agent.avg_reward[0].fill_(30.0)
    agent.policy.epsilon = 0.2
    w0, rbar0 = agent.w[0].clone(), 30.0
    L, U, R = grid.LEFT, grid.UP, grid.RIGHT
    # Slot 0: (2,2),(4,2) -> right/right -> (3,2),(5,2); a' = slot 1's (right, right).
    # Slot 1: (3,2),(5,2) -> right/right -> (4,2),(6,2), truncated: expected Sarsa there.
    # Slot 2 (after the reset): (3,1),(6,1) -> right/left: pending, a' from the next batch.
    cells = [[(2, 2), (4, 2)], [(3, 2), (5, 2)], [(3, 1), (6, 1)]]
    nxt = [[(3, 2), (5, 2)], [(4, 2), (6, 2)], [(4, 1), (5, 1)]]
    moves = [[R, R], [R, R], [R, L]]
    rewards = [40.0, 25.0, 35.0]
    agent.update(make_batch(cells, moves, rewards, nxt, [False, True, False]))

    def feats(c):  # by hand: cell of UAV 0, 18 + cell of UAV 1, pair offset, regions, bias
        (x1, y1), (x2, y2) = c
        dx, dy = max(-2, min(2, x2 - x1)), max(-2, min(2, y2 - y1))
        regions = 61 + ((x1 - 1) // 5) * 2 + (x2 - 1) // 5  # x in 1..5: region 0, x = 6: 1
        return [flat(x1, y1, 3), 18 + flat(x2, y2, 3), 36 + (dx + 2) * 5 + (dy + 2), regions, 65]

    def q(w, c, joint):
        return sum(w[k, joint].item() for k in feats(c))

    rr = R * 4 + R
    q_next = [q(w0, nxt[1], j) for j in range(16)]
    allowed = [j % 4 != R for j in range(16)]  # UAV 1 at (6, 2) cannot move right
    best = max(v for v, ok in zip(q_next, allowed, strict=True) if ok)
    mean = sum(v for v, ok in zip(q_next, allowed, strict=True) if ok) / sum(allowed)
    boot = [q(w0, nxt[0], rr), 0.8 * best + 0.2 * mean]
    deltas = []
    for r, b, c in zip(rewards[:2], boot, cells[:2], strict=True):
        if variant == "differential":
            deltas.append(r - rbar0 + b - q(w0, c, rr))
        else:
            deltas.append(r + 0.8 * b - q(w0, c, rr))
    expected = w0.clone()
    touched = {}
    for d, c in zip(deltas, cells[:2], strict=True):
        for k in feats(c):
            touched.setdefault(k, []).append(d / 5)
    for k, v in touched.items():
        if batch_step == "sum" or len(v) == 1:
            expected[k, rr] += 0.4 * sum(v)
        else:
            expected[k, rr] += (1 - 0.6 ** len(v)) * sum(v) / len(v)
    # Shared by both slots: the offset (2, 0), the regions (0, 0) and (0, 0), the bias.
    assert [len(v) for v in touched.values()].count(2) == 3
    assert torch.allclose(agent.w[0], expected, rtol=0, atol=1e-12)
    if variant == "differential":
        gain = 0.3 * 2 if batch_step == "sum" else (1 - 0.7**2)
        assert agent.avg_reward[0].item() == pytest.approx(
            rbar0 + gain * sum(deltas) / 2, abs=1e-12
        )
    else:
        assert agent.avg_reward[0].item() == rbar0
    # Slot 2 waits for its next action: the next batch's first one, (up, left).
    assert agent.pending[0] is not None and agent.pending[0]["rows"].tolist() == [True]
    w1, rbar1 = agent.w[0].clone(), agent.avg_reward[0].item()
    rl, ul = R * 4 + L, U * 4 + L
    agent.update(make_batch([nxt[2]], [[U, L]], [10.0], [[(4, 2), (4, 1)]], [False]))
    if variant == "differential":
        d2 = 35.0 - rbar1 + q(w1, nxt[2], ul) - q(w1, cells[2], rl)
    else:
        d2 = 35.0 + 0.8 * q(w1, nxt[2], ul) - q(w1, cells[2], rl)
    changed = (agent.w[0] != w1).nonzero().tolist()
    assert changed == [[k, rl] for k in sorted(feats(cells[2]))]
    for k in feats(cells[2]):
        assert agent.w[0, k, rl].item() == pytest.approx(w1[k, rl].item() + 0.4 * d2 / 5, abs=1e-12)
    assert agent.updates[0] == 3


def test_a_batch_that_does_not_continue_the_pending_one_is_refused():
    cfg = load_config("tiny_1uav", ["agent=linear_sarsa", "train.envs=4"])
    env = UavNomaEnv(cfg.scenario, batch_size=4, seed=0)
    agent = make_agent(cfg, env.sim, seed=0)
    collector = Collector(
        env,
        agent.policy,
        frames_per_batch=4 * 3,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )
    batches = iter(collector)
    agent.update(next(batches))
    batch = next(batches)
    batch["agents", "info", "cell_index"][:, 0] = (
        batch["agents", "info", "cell_index"][:, 0] + 1
    ) % 25
    with pytest.raises(RuntimeError, match="does not continue"):
        agent.update(batch)
    collector.shutdown()


# ----------------------------------------------------------------------------- behaviour
def test_masked_joint_actions_are_never_chosen():
    cfg = load_config("paper_2uav", ["agent=linear_sarsa"])
    env = UavNomaEnv(cfg.scenario, batch_size=64, seed=1)
    agent = make_agent(cfg, env.sim, seed=2)
    # Random weights favour masked moves half of the time if the mask were ignored.
    agent.w[0].normal_(0, 10, generator=torch.Generator().manual_seed(0))
    for eps in (1.0, 0.3, 0.0):
        agent.policy.epsilon = eps
        collector = Collector(
            env,
            agent.policy,
            frames_per_batch=64 * 40,
            total_frames=64 * 40,
            auto_register_policy_transforms=False,
        )
        batch = next(iter(collector))
        collector.shutdown()
        chosen = batch["agents", "action_mask"].gather(-1, batch["agents", "action"][..., None])
        assert chosen.all(), eps
        assert not batch["next", "agents", "info", "invalid_move"].any()
    greedy = run_test(agent.greedy_policy(), cfg.scenario, cfg.eval)
    assert greedy.cells.min() >= 1  # and the greedy test run stays on the grid
    assert (greedy.cells[..., 0] <= 20).all() and (greedy.cells[..., 1] <= 10).all()


def test_learns_the_tiny_optimum(tmp_path):
    cfg = load_config(
        "tiny_1uav",
        [
            "agent=linear_sarsa",
            "train.total_frames=1500000",
            "train.eval_every=0",
            "train.progress=false",
            "agents.linear_sarsa.epsilon.decay_frames=1000000",
        ],
    )
    trainer = Trainer(cfg, tmp_path)
    metrics = trainer.run()
    result = run_test(trainer.agent.greedy_policy(), cfg.scenario, cfg.eval)
    path = [tuple(c) for c in result.cells[:, 0].tolist()]  # from (5, 1); the user is at (2, 4)
    dist = [abs(x - 2) + abs(y - 4) for x, y in path]
    assert dist[:7] == [6, 5, 4, 3, 2, 1, 0]  # a shortest path
    assert max(dist[7:]) <= 1  # then it never leaves the user's side
    static = oracle_static(cfg.scenario)
    assert result.steady_state >= 0.99 * static.expected_sum_rate
    assert metrics["test_steady_sum_rate"] == pytest.approx(result.steady_state)
    # The greedy action is optimal in every state, by value iteration on the joint MDP.
    score = oracle_vi(cfg.scenario, gamma=0.9, n_draws=64).compare_to_optimal(
        trainer.agent.joint_q()
    )
    assert score["optimal_action_share"] == 1.0, score


# ----------------------------------------------------------------------------- resume, CLI
@pytest.mark.parametrize(
    ("variant", "n_steps"), [("differential", 1), ("discounted", 1), ("differential", 3)]
)
def test_resume_after_a_crash_equals_the_uninterrupted_run(tmp_path, variant, n_steps):
    # T = 7 does not divide the 20-slot episodes: truncations fall inside and at the end of
    # batches, and most batches leave pending transitions (n-step: windows of 3 across them).
    cfg = load_config(
        "small_2uav",
        [
            "agent=linear_sarsa",
            f"agents.linear_sarsa.variant={variant}",
            f"agents.linear_sarsa.n_steps={n_steps}",
            "agents.linear_sarsa.epsilon.decay_frames=1000",
            "train.envs=8",
            "train.steps_per_batch=7",
            "train.total_frames=1064",  # 133 slots: ends mid-episode
            "train.eval_every=0",
            "train.checkpoint_every=4",
            "train.progress=false",
        ],
    )
    full = Trainer(cfg, tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "cut").run(stop_after=9)  # last checkpoint: batch 8
    resumed = Trainer(cfg, tmp_path / "cut").run(resume=True)
    x = torch.load(RunDir(tmp_path / "full").checkpoints()[0], weights_only=False)["agent"]
    y = torch.load(RunDir(tmp_path / "cut").checkpoints()[0], weights_only=False)["agent"]
    assert torch.equal(x["w"], y["w"]) and torch.equal(x["avg_reward"], y["avg_reward"])
    assert x["pending"].keys() == y["pending"].keys()
    for key in x["pending"]:
        assert torch.equal(x["pending"][key], y["pending"][key]), key
    assert x["updates"] == y["updates"] and x["epsilon"] == y["epsilon"]
    assert torch.equal(x["generator"], y["generator"])
    assert bool((x["w"] != 0).any())
    for key in ("env_steps", "test_steady_sum_rate", "test_final_cells", "episodes"):
        assert full[key] == resumed[key]


def test_sequential_mode_needs_one_copy_and_runs():
    with pytest.raises(ConfigError, match=r"train\.envs=1"):
        load_config("tiny_1uav", ["agent=linear_sarsa", "agents.linear_sarsa.mode=sequential"])
    cfg = load_config(
        "tiny_1uav",
        ["agent=linear_sarsa", "agents.linear_sarsa.mode=sequential", "train.envs=1"],
    )
    env = UavNomaEnv(cfg.scenario, batch_size=1, seed=0)
    agent = make_agent(cfg, env.sim, seed=0)
    collector = Collector(
        env,
        agent.policy,
        frames_per_batch=1,
        total_frames=45,
        auto_register_policy_transforms=False,
    )
    for batch in collector:
        agent.update(batch)
    collector.shutdown()
    # 45 slots, two truncations (slots 20 and 40, stepped at once), the last slot pending.
    assert agent.updates[0] == 44 and agent.pending[0] is not None


def test_config_rejects_duplicate_tilings():
    with pytest.raises(ConfigError, match="n_tilings"):
        load_config("tiny_1uav", ["agents.linear_sarsa.n_tilings=8"])
    assert "linear_sarsa" in AGENTS


def test_train_py_end_to_end(tmp_path, train_tiny):
    run_dir = tmp_path / "r"
    metrics = train_tiny("linear_sarsa", run_dir, 20480)
    assert metrics["agent"] == "linear_sarsa" and metrics["complete"]
    assert math.isfinite(metrics["test_steady_sum_rate"])
    tables = torch.load(run_dir / "tables.pt")
    assert tables["w"].shape == (25 + 1, 4)


def test_sequential_mode_is_the_textbook_algorithm_step_for_step(tmp_path):
    frames = 610  # 30 truncations (every 20 slots); the last transition stays pending
    a = "agents.linear_sarsa"
    cfg = load_config(
        "small_2uav",
        [
            "agent=linear_sarsa",
            f"{a}.mode=sequential",
            f"{a}.dtype=float64",
            f"{a}.alpha=0.3",
            f"{a}.beta=0.05",
            f"{a}.epsilon.decay_frames=500",
            "train.envs=1",
            "train.steps_per_batch=10",
            f"train.total_frames={frames}",
            "train.eval_every=0",
            "train.progress=false",
        ],
    )
    trainer = Trainer(cfg, tmp_path)
    assert frames % trainer.frames_per_batch == 0  # one copy, T slots a batch, whole batches
    trainer.run()
    # Sutton & Barto's differential semi-gradient Sarsa box (10.3), written as a plain loop
    # over single env steps, on an env and an exploration stream seeded like the trainer's.
    env_seed, agent_seed = run_seeds(cfg.seed)
    # A sequential run's env draws its copy's own counter-based stream (env_seeding=auto).
    env = UavNomaEnv(cfg.scenario, batch_size=1, seed=env_seed, seeding="per_copy")
    agent = LinearSarsa(cfg.agent_config, env.sim, agent_seed)
    w, feats, c = agent.w[0], agent.features.active, cfg.agent_config  # the loop is w's only writer
    n = agent.features.n_active
    rbar = 0.0

    def q(cells, joint):
        return w[feats(cells), joint].sum().item()

    agent.policy.epsilon = epsilon_at(c.epsilon, 0)
    td = agent.policy(env.reset())  # A_0
    for frame in range(frames):
        out, td = env.step_and_maybe_reset(td)  # take A, observe R, S'
        cells = out["agents", "info", "cell_index"][0]
        joint = joint_actions(out["agents", "action"], 4).item()
        nxt = out["next"]
        cells2 = nxt["agents", "info", "cell_index"][0]
        truncated = nxt["done"].item()
        if not truncated:
            if frame + 1 == frames:
                break  # its A' is never chosen: the trainer keeps it pending
            agent.policy.epsilon = epsilon_at(c.epsilon, frame + 1)
            td = agent.policy(td)  # choose A' from S' (epsilon-greedy on the current w)
            boot = q(cells2, joint_actions(td["agents", "action"], 4).item())
        else:  # S' is never acted in: expected Sarsa under the current epsilon
            eps = epsilon_at(c.epsilon, frame)
            allowed = joint_action_mask(nxt["agents", "action_mask"])[0]
            values = torch.tensor([q(cells2, j) for j in range(16)], dtype=torch.float64)[allowed]
            boot = (1 - eps) * values.max().item() + eps * values.mean().item()
        delta = nxt["reward"].item() - rbar + boot - q(cells, joint)
        rbar += c.beta * delta
        w[feats(cells), joint] += c.alpha / n * delta
        agent._changed()  # the policy reads this loop's weights: tell it they changed
        if truncated and frame + 1 < frames:
            agent.policy.epsilon = epsilon_at(c.epsilon, frame + 1)
            td = agent.policy(td)  # the first action of the next episode
    assert torch.allclose(trainer.agent.w[0], w, rtol=0, atol=1e-9)
    assert trainer.agent.avg_reward[0].item() == pytest.approx(rbar, abs=1e-9)
    assert trainer.agent.updates[0] == frames - 1


def test_more_than_four_uavs_is_refused_with_a_message(tmp_path):
    cfg = load_config("n8_uav", ["agent=linear_sarsa"])
    with pytest.raises(ConfigError, match="one weight vector per joint action"):
        Trainer(cfg, tmp_path)


@pytest.mark.parametrize(
    ("features", "clip", "regions"), [("onehot", 2, 0), ("tiles", 2, 5), ("tiles", 0, 3)]
)
def test_feature_table_gives_the_computed_features(features, clip, regions):
    # Small joint spaces gather the active features from a table made by the same function.
    f = StateFeatures(7, 5, 2, features, clip, 3, 2, regions)
    assert f._table is not None
    cells = torch.randint(35, (50, 3, 2), generator=torch.Generator().manual_seed(1))
    assert torch.equal(f.active(cells), f._active(cells))
    big = StateFeatures(40, 20, 4, features, clip, 3, 2, regions)
    assert big._table is None  # 800^4 joint states: computed per call
