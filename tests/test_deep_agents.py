"""The deep Q-learners (dqn, idqn, vdn, qmix): learning, masks, targets, replay, resume, CLI."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from deepnoma.agents import AGENTS, make_agent, trainability_problems
from deepnoma.agents.deep_common import RunningMoments, discount_sum
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.oracles import oracle_static, oracle_vi
from deepnoma.training.run_dir import RunDir
from deepnoma.training.trainer import RunInterrupted, Trainer

ROOT = Path(__file__).resolve().parents[1]
DEEP = ["dqn", "idqn", "vdn", "qmix"]
NO_TRANSFORMS = {"auto_register_policy_transforms": False}
FAST = ["train.progress=false", "train.eval_every=0", "train.log_every=1000"]


def small_run(agent: str, preset: str, *extra: str):
    """A config that learns in seconds: 64 copies x 20 slots per batch."""
    return load_config(
        preset,
        [
            f"agent={agent}",
            "train.envs=64",
            "train.steps_per_batch=20",
            "train.checkpoint_every=1000",
            "eval.draws=16",
            *FAST,
            *extra,
        ],
    )


def collect(agent, env: UavNomaEnv, frames: int) -> TensorDictBase:
    collector = Collector(
        env,
        agent.policy,
        frames_per_batch=frames,
        total_frames=-1,
        track_traj_ids=False,
        **NO_TRANSFORMS,
    )
    try:
        return next(iter(collector))
    finally:
        collector.shutdown()


def build(agent: str, preset: str = "tiny_2uav", *overrides: str, envs: int = 16):
    cfg = load_config(preset, [f"agent={agent}", *overrides])
    env = UavNomaEnv(cfg.scenario, batch_size=envs, seed=1)
    torch.manual_seed(0)
    return cfg, env, make_agent(cfg, env.sim, seed=2)


def target_pairs(loss) -> list[tuple[str, torch.Tensor, torch.Tensor]]:
    """(name, online, target) for every parameter a TorchRL loss keeps a target copy of."""
    out = []
    for name, _ in loss.named_children():
        if name.startswith("target_") and name.endswith("_params"):
            online = getattr(loss, name[len("target_") :])
            target = getattr(loss, name)
            for key, value in online.items(True, True):
                out.append((f"{name}/{key}", value, target.get(key)))
    return out


def tensors(obj, prefix: str = ""):
    """Every tensor in a nested state (dicts, lists, tensordicts), by path."""
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, TensorDictBase):
        for key, value in obj.items(True, True):
            yield f"{prefix}/{key}", value
    elif isinstance(obj, dict):
        for key, value in obj.items():
            yield from tensors(value, f"{prefix}/{key}")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            yield from tensors(value, f"{prefix}/{i}")


def assert_same_state(a, b) -> None:
    ta, tb = dict(tensors(a)), dict(tensors(b))
    assert ta.keys() == tb.keys()
    for key in ta:
        assert torch.equal(ta[key], tb[key]), key


# ----------------------------------------------------------------------------- registry, config
def test_registry_and_config_sections_list_the_deep_learners():
    assert set(DEEP) <= set(AGENTS)
    cfg = load_config("tiny_1uav", ["agent=qmix", "agents.qmix.n_steps=3"])
    assert cfg.agent_config.n_steps == 3 and cfg.agents.dqn.double_dqn


def test_dqn_rejects_more_joint_actions_than_it_can_output():
    ok = load_config("n4_uav", ["agent=dqn"])
    assert not trainability_problems(ok)  # 4^4 = 256 outputs
    hover = load_config("n4_uav", ["agent=dqn", "scenario.hover=true"])
    (problem,) = trainability_problems(hover)
    assert "5^4 = 625" in problem and "idqn" in problem
    env = UavNomaEnv(hover.scenario, batch_size=1)
    with pytest.raises(ValueError, match="joint-action outputs"):
        make_agent(hover, env.sim, seed=0)


# ----------------------------------------------------------------------------- (1) learning
def test_dqn_learns_the_tiny_problem_and_needs_reward_normalization(tmp_path):
    """One UAV, one always-present user: the optimum oscillates on the user's cell.

    Every cell of ``tiny_1uav`` earns at least 98.9% of the best one, so "99% of the oracle"
    says little there: the test asks for the value-iteration optimum of the test trajectory.
    The same run on raw rewards (``reward_norm=fixed`` with shift 0, scale 1) does not get
    there: the 0.24 bit/s/Hz spread between cells is lost next to Q-values near 209.
    """
    budget = ["train.total_frames=20000"]
    cfg = small_run("dqn", "tiny_1uav", *budget)
    vi = oracle_vi(cfg.scenario, gamma=cfg.agents.dqn.gamma, n_draws=16)
    best = float(
        vi.trajectory(n_slots=cfg.eval.slots).expected_reward[-cfg.eval.steady_slots :].mean()
    )
    static = oracle_static(cfg.scenario, n_draws=16).expected_sum_rate
    normalized = Trainer(cfg, tmp_path / "norm").run()
    assert normalized["test_steady_sum_rate"] >= best - 1e-4
    assert normalized["test_steady_sum_rate"] >= 0.99 * static
    raw_cfg = small_run("dqn", "tiny_1uav", *budget, "agents.dqn.reward_norm=fixed")
    raw = Trainer(raw_cfg, tmp_path / "raw").run()
    assert raw["test_steady_sum_rate"] < best - 0.01


# Every learner's run to the optimum of a tiny problem: tests/test_registry.py.


# ----------------------------------------------------------------------------- (2) masks
@pytest.mark.parametrize("agent", DEEP)
@pytest.mark.parametrize("eps", [1.0, 0.0])
def test_a_masked_action_is_never_chosen(agent, eps):
    _, env, learner = build(agent, "tiny_2uav", envs=64)
    learner.explore.eps.fill_(eps)
    batch = collect(learner, env, 64 * 30)
    mask = batch["agents", "action_mask"]
    chosen = mask.gather(-1, batch["agents", "action"].unsqueeze(-1))
    assert chosen.all()
    assert not batch["next", "agents", "info", "invalid_move"].any()
    # The greedy policy too, from every cell of the edge (where masks bite).
    td = env.reset()
    action = learner.greedy_policy()(td.clone())["agents", "action"]
    assert td["agents", "action_mask"].gather(-1, action.unsqueeze(-1)).all()


def test_dqn_masks_the_td_target_max():
    """The loss's target is r + gamma * (max over possible next joint actions)."""
    cfg, env, learner = build("dqn", "tiny_2uav", "agents.dqn.double_dqn=false")
    learner.update(collect(learner, env, 16 * 20))  # stores; no step before learning_starts
    sample = learner._loss_input(learner.replay.sample())
    value_net = learner._greedy[0]  # mask -> MLP -> masked QValueModule
    with torch.no_grad():
        nxt = sample["next"].clone()
        masked = value_net(nxt.clone())["joint_chosen_action_value"]
        unmasked = value_net[1](nxt.clone())["joint_action_value"].max(-1, keepdim=True).values
        now = value_net(sample.clone())["joint_action_value"]
        pred = now.gather(-1, sample["joint_action"].unsqueeze(-1))
    assert (unmasked > masked + 1e-3).any()  # the mask matters on these samples
    target = sample["next", "reward"] + cfg.agents.dqn.gamma * masked  # target net == online
    learner.loss(sample)
    assert torch.allclose(sample["td_error"], (pred - target) ** 2, atol=1e-5)


# ----------------------------------------------------------------------------- (3) targets, replay
def one_gradient_step(agent: str, *overrides: str):
    cfg, env, learner = build(
        agent,
        "tiny_2uav",
        f"agents.{agent}.learning_starts=0",
        f"agents.{agent}.updates_per_batch=1",
        *overrides,
    )
    batch = collect(learner, env, 16 * 10)
    return cfg, env, learner, batch


@pytest.mark.parametrize("agent", DEEP)
def test_hard_target_copies_every_interval_and_lags_in_between(agent):
    _, _, learner, batch = one_gradient_step(
        agent, f"agents.{agent}.target_update=hard", f"agents.{agent}.hard_update_interval=3"
    )
    pairs = target_pairs(learner.loss)
    assert pairs and all(torch.equal(o, t) for _, o, t in pairs)  # equal at the start
    for step in (1, 2, 3):
        learner.update(batch)
        same = [torch.equal(o, t) for _, o, t in target_pairs(learner.loss)]
        if step < 3:
            assert not all(same), step  # the online net moved, the target did not
        else:
            assert all(same)  # copied on the 3rd gradient step


@pytest.mark.parametrize("agent", DEEP)
def test_soft_target_moves_by_tau(agent):
    tau = 0.25
    _, _, learner, batch = one_gradient_step(agent, f"agents.{agent}.tau={tau}")
    before = {k: t.clone() for k, _, t in target_pairs(learner.loss)}
    learner.update(batch)
    for key, online, target in target_pairs(learner.loss):
        expected = torch.lerp(before[key], online, tau)
        assert torch.allclose(target, expected, atol=1e-7), key
    assert any(not torch.equal(before[k], t) for k, _, t in target_pairs(learner.loss))


@pytest.mark.parametrize("agent", DEEP)
def test_replay_holds_single_transitions_capped_at_buffer_size(agent):
    _, env, learner = build(
        agent,
        "tiny_2uav",
        f"agents.{agent}.buffer_size=500",
        f"agents.{agent}.learning_starts=1000000000",
    )
    collector = Collector(
        env, learner.policy, frames_per_batch=160, total_frames=-1, **NO_TRANSFORMS
    )
    sizes = []
    for i, batch in zip(range(4), collector, strict=False):
        assert batch.shape == (16, 10)
        learner.update(batch)
        sizes.append(len(learner.replay))
        if i == 0:
            stored = learner.replay[:]
            assert stored.batch_size == (160,)
            mask = batch["agents", "action_mask"].reshape(-1, 2, 4)
            assert torch.equal(stored["agents", "action_mask"], mask)
    collector.shutdown()
    assert sizes == [160, 320, 480, 500]
    assert learner.replay.sample().batch_size == (learner.cfg.batch_size,)


def test_checkpoint_stores_only_the_written_replay_rows_and_restores_them(agent="vdn"):
    _, env, learner = build(agent, "tiny_2uav", f"agents.{agent}.learning_starts=1000000000")
    learner.update(collect(learner, env, 160))
    state = learner.state_dict()
    rows = state["replay"]["_storage"]["_storage"]
    assert {int(t.shape[0]) for t in rows.values()} == {160}  # not the 100,000 preallocated
    _, _, fresh = build(agent, "tiny_2uav", f"agents.{agent}.learning_starts=1000000000")
    fresh.load_state_dict(state)
    assert len(fresh.replay) == 160
    assert torch.equal(fresh.replay[:]["next", "reward"], learner.replay[:]["next", "reward"])
    # Sampling after the restore draws the same rows as the original would.
    assert torch.equal(fresh.replay.sample()["index"], learner.replay.sample()["index"])


# ----------------------------------------------------------------------------- n-step, rewards
def naive_n_step(reward, done, next_state, n, gamma):
    """Reference loop: [B, T] windows that stop at a done (truncation) and bootstrap there."""
    b, t = done.shape
    out_r, out_m, out_s = torch.zeros_like(reward), torch.zeros(b, t, dtype=torch.long), []
    out_s = torch.zeros_like(next_state)
    for i in range(b):
        for j in range(t - n + 1):
            acc, m = torch.zeros_like(reward[i, j]), 0
            for k in range(n):
                acc = acc + gamma**k * reward[i, j + k]
                m = k + 1
                if done[i, j + k]:
                    break
            out_r[i, j], out_m[i, j], out_s[i, j] = acc, m, next_state[i, j + m - 1]
    return out_r, out_m, out_s


@pytest.mark.parametrize(
    ("agent", "reward_key", "obs_key"),
    [("dqn", ("reward",), ("state",)), ("idqn", ("agents", "reward"), ("agents", "observation"))],
)
def test_n_step_returns_stop_at_truncation_and_bootstrap_there(agent, reward_key, obs_key):
    n, gamma = 3, 0.5
    _, env, learner = build(
        agent,
        "small_2uav",
        f"agents.{agent}.n_steps={n}",
        f"agents.{agent}.gamma={gamma}",
        f"agents.{agent}.learning_starts=1000000000",
        envs=4,
    )
    collector = Collector(
        env, learner.policy, frames_per_batch=4 * 15, total_frames=-1, **NO_TRANSFORMS
    )
    batches = [b for _, b in zip(range(3), collector, strict=False)]
    collector.shutdown()
    for b in batches:
        learner.update(b)
    full = torch.cat(batches, 1)  # [4, 45], episodes of 20 slots truncate inside
    assert full["next", "truncated"].any()
    ref_r, ref_m, ref_s = naive_n_step(
        full.get(("next", *reward_key)),
        full["next", "done"][..., 0],
        full.get(("next", *obs_key)),
        n,
        gamma,
    )
    stored = learner.replay[:]
    # Extends of 15 - n, then 15 transitions per copy, in time order.
    parts = [stored[: 4 * (15 - n)].reshape(4, 15 - n)]
    parts += [stored[4 * (15 - n) + 60 * k :][:60].reshape(4, 15) for k in range(2)]
    got = torch.cat(parts, 1)  # [4, 45 - n]
    width = got.shape[1]
    assert torch.allclose(got.get(("next", *reward_key)), ref_r[:, :width], atol=1e-4)
    assert torch.equal(got["steps_to_next_obs"].reshape(4, width), ref_m[:, :width])
    assert torch.equal(got.get(("next", *obs_key)), ref_s[:, :width])
    assert not got["next", "terminated"].any()  # continuing: always bootstrap


def test_running_moments_match_the_batch_statistics_and_normalize_n_step_sums():
    stats = RunningMoments(torch.device("cpu"))
    data = [torch.randn(37, 2) * 3 + 20, torch.randn(5, 2) - 50, torch.randn(100, 2) + 21]
    for x in data:
        stats.update(x)
    flat = torch.cat([x.reshape(-1) for x in data]).double()
    assert torch.allclose(stats.mean, flat.mean())
    assert torch.allclose(stats.std, flat.std(unbiased=False))
    _, _, learner = build("dqn", "tiny_1uav", "agents.dqn.gamma=0.5")
    learner.reward_moments = stats
    r = torch.tensor([[20.0], [23.0], [-50.0]])
    per_slot = learner.normalize_reward(r)
    assert torch.allclose(per_slot.double(), (r.double() - stats.mean) / stats.std, atol=1e-6)
    # A 2-step sum r0 + 0.5 r1 normalizes like the sum of the normalized slots.
    pair = r[:2]
    summed = pair[0] + 0.5 * pair[1]
    got = learner.normalize_reward(summed.view(1, 1), torch.tensor([2]))
    assert torch.allclose(got[0], per_slot[0] + 0.5 * per_slot[1], atol=1e-5)
    assert math.isclose(float(discount_sum(torch.tensor(3), 0.5)), 1.75)


def test_running_normalization_standardizes_the_rewards_the_loss_sees():
    _, env, learner = build("vdn", "small_2uav", "agents.vdn.learning_starts=1000000000")
    batch = collect(learner, env, 16 * 40)
    learner.update(batch)
    sample = learner._loss_input(learner.replay[:])
    r = sample["next", "reward"].double()
    assert abs(float(r.mean())) < 1e-4 and abs(float(r.std(unbiased=False)) - 1) < 1e-4
    fixed = build(
        "vdn",
        "small_2uav",
        "agents.vdn.reward_norm=fixed",
        "agents.vdn.reward_shift=-30",
        "agents.vdn.reward_scale=0.1",
    )[2]
    raw = torch.tensor([[30.0], [-50.0]])
    assert torch.allclose(fixed.normalize_reward(raw), torch.tensor([[0.0], [-8.0]]))


def test_idqn_team_reward_gives_every_uav_the_team_reward():
    _, env, learner = build("idqn", "tiny_2uav", "agents.idqn.reward=team")
    batch = collect(learner, env, 16 * 5)
    learner.update(batch)
    sample = learner._loss_input(learner.replay[:])
    team = sample["next", "reward"]
    assert torch.equal(sample["next", "agents", "reward"], team.unsqueeze(-2).expand(-1, 2, 1))
    assert sample["next", "agents", "done"].shape == (80, 2, 1)


# ----------------------------------------------------------------------------- (4) resume
RESUME = {
    "dqn": ["agents.dqn.n_steps=3", "agents.dqn.target_update=hard", "agents.dqn.dueling=true"],
    "idqn": ["agents.idqn.reward=team", "agents.idqn.n_steps=2"],
    "vdn": [],
    "qmix": ["agents.qmix.n_steps=2", "agents.qmix.target_update=hard"],
}


@pytest.mark.parametrize("agent", DEEP)
def test_resume_after_a_crash_equals_the_uninterrupted_run(tmp_path, agent):
    a = f"agents.{agent}"
    cfg = load_config(
        "tiny_2uav",
        [
            f"agent={agent}",
            "train.envs=16",
            "train.steps_per_batch=10",
            "train.total_frames=960",
            "train.checkpoint_every=2",
            "eval.draws=4",
            *FAST,
            f"{a}.learning_starts=200",
            f"{a}.updates_per_batch=3",
            f"{a}.batch_size=32",
            f"{a}.buffer_size=500",  # wraps around: the write cursor matters
            f"{a}.hard_update_interval=4",
            f"{a}.epsilon.decay_frames=800",
            *RESUME[agent],
        ],
    )
    full = Trainer(cfg, tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "cut").run(stop_after=3)  # last checkpoint: batch 2
    resumed = Trainer(cfg, tmp_path / "cut").run(resume=True)
    x = torch.load(RunDir(tmp_path / "full").checkpoints()[0], weights_only=False)
    y = torch.load(RunDir(tmp_path / "cut").checkpoints()[0], weights_only=False)
    assert x["agent"]["gradient_steps"] == y["agent"]["gradient_steps"] == 6 * 3 - 3
    assert_same_state(x["agent"]["loss"], y["agent"]["loss"])  # online + target weights
    assert_same_state(x["agent"]["optimizer"], y["agent"]["optimizer"])
    assert_same_state(x["agent"], y["agent"])  # replay, n-step window, statistics, ...
    assert x["agent"]["target_updater"] == y["agent"]["target_updater"]
    for key in ("env_steps", "test_steady_sum_rate", "test_final_cells", "episodes"):
        assert full[key] == resumed[key]


# ----------------------------------------------------------------------------- (5) train.py


# train.py and evaluate.py end to end for every learner: tests/test_registry.py.
