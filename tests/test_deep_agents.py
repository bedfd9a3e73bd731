"""The deep Q-learners (dqn, idqn, vdn, qmix): learning, masks, targets, replay, resume, CLI."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from deepnoma.agents import AGENTS, trainability_problems
from deepnoma.agents import make_agent as _make_agent
from deepnoma.agents.deep_common import (
    MaskedEGreedy,
    RunningMoments,
    discount_sum,
    init_linear_params_,
)
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.errors import CheckpointError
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


def make_agent(cfg, sim, seed):
    """The deep learner of one seed itself (``make_agent`` wraps it as a one-member stack)."""
    return _make_agent(cfg, sim, seed).members[0]


def build(agent: str, preset: str = "tiny_2uav", *overrides: str, envs: int = 16):
    cfg = load_config(preset, [f"agent={agent}", *overrides])
    env = UavNomaEnv(cfg.scenario, batch_size=envs, seed=1)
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


# ----------------------------------------------------------------------------- own generators
@pytest.mark.parametrize(
    "agent", ["dqn", "vdn", *(pytest.param(a, marks=pytest.mark.slow) for a in ("idqn", "qmix"))]
)
def test_a_learner_owns_its_generators_and_leaves_the_global_ones_alone(tmp_path, agent):
    """Weights, exploration and replay depend on the seed alone, never on torch's global RNG."""
    cfg = small_run(
        agent, "tiny_2uav", "train.total_frames=3840", f"agents.{agent}.learning_starts=0"
    )
    torch.manual_seed(123)
    before = torch.get_rng_state()
    first = Trainer(cfg, tmp_path / "a").run()
    assert torch.equal(torch.get_rng_state(), before)  # nothing drew from or reseeded it
    torch.manual_seed(456)  # another global state: the same run
    second = Trainer(cfg, tmp_path / "b").run()
    x = torch.load(RunDir(tmp_path / "a").checkpoints()[0], weights_only=False)
    y = torch.load(RunDir(tmp_path / "b").checkpoints()[0], weights_only=False)
    assert_same_state(x["agent"], y["agent"])
    assert first["test_steady_sum_rate"] == second["test_steady_sum_rate"]
    env = UavNomaEnv(cfg.scenario, batch_size=4, seed=1)
    other = make_agent(cfg, env.sim, seed=3)
    assert not torch.equal(
        next(iter(other.loss.parameters())),
        next(iter(make_agent(cfg, env.sim, 2).loss.parameters())),
    )


def test_linear_init_draws_torch_defaults_from_the_given_generator():
    net = torch.nn.Sequential(torch.nn.Linear(400, 300), torch.nn.ReLU(), torch.nn.Linear(300, 2))
    init_linear_params_(net, torch.Generator().manual_seed(0))
    w, b = net[0].weight, net[0].bias
    bound = 1 / math.sqrt(400)
    assert w.abs().max() <= bound and b.abs().max() <= bound
    # U(-a, a) has variance a^2 / 3; 120k draws put the estimate within 2%.
    assert abs(w.var().item() / (bound**2 / 3) - 1) < 0.02
    assert net[2].weight.abs().max() <= 1 / math.sqrt(300)
    again = torch.nn.Sequential(torch.nn.Linear(400, 300), torch.nn.ReLU(), torch.nn.Linear(300, 2))
    init_linear_params_(again, torch.Generator().manual_seed(0))
    assert all(torch.equal(p, q) for p, q in zip(net.parameters(), again.parameters(), strict=True))

    class Scaled(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.scale = torch.nn.Parameter(torch.ones(3))

    with pytest.raises(TypeError, match=r"'scale'.*not a linear layer's weight or bias"):
        init_linear_params_(Scaled(), torch.Generator())


def test_masked_egreedy_explores_uniformly_among_allowed_actions_from_its_own_stream():
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    mask = torch.tensor([[True, False, True, True]]).expand(30000, 4)
    td = TensorDict({"a": torch.ones(30000, dtype=torch.long), "m": mask}, [30000])
    explore = MaskedEGreedy("a", "m", eps=1.0, seed=5, device=torch.device("cpu"))
    state = explore.generator.get_state()
    out = explore(td.clone())["a"]
    counts = torch.bincount(out, minlength=4).double() / 30000
    assert counts[1] == 0  # masked out, although it is the greedy action
    assert torch.allclose(
        counts[[0, 2, 3]], torch.full((3,), 1 / 3, dtype=torch.float64), atol=0.015
    )
    explore.generator.set_state(state)
    explore.eps.fill_(0.25)
    half = explore(td.clone())["a"]
    assert abs((half != 1).double().mean().item() - 0.25) < 0.015
    # The stream advances by the same amount whatever eps is (a resumed run draws alike).
    explore.eps.fill_(0.0)
    after = explore.generator.get_state()
    explore.generator.set_state(state)
    assert torch.equal(explore(td.clone())["a"], td["a"])
    assert torch.equal(explore.generator.get_state(), after)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        explore.eps.fill_(1.0)
        assert torch.equal(explore(td.clone())["a"], td["a"])


def test_a_checkpoint_from_the_global_rng_era_is_refused():
    _, _, learner = build("vdn")
    state = learner.state_dict()
    del state["explore_generator"]
    with pytest.raises(CheckpointError, match=r"older deepnoma.*global generator"):
        learner.load_state_dict(state)


# ----------------------------------------------------------------------------- demand map
@pytest.mark.parametrize("agent", DEEP)
@pytest.mark.parametrize("encoder", ["mlp", "cnn"])
def test_the_demand_map_reaches_the_q_values_and_the_replay(agent, encoder):
    demand = ["scenario.observation.demand=presence", f"agents.{agent}.encoder={encoder}"]
    a = f"agents.{agent}"
    _, env, learner = build(
        agent, "tiny_2uav", *demand, f"{a}.learning_starts=0", f"{a}.batch_size=32", envs=16
    )
    batch = collect(learner, env, 16 * 10)
    assert batch["demand"].shape == (16, 10, 5, 5)
    learner.set_progress(0)
    # The DemandEncoder's parameters: its layers are held as ``net`` inside the value network.
    before = {n: p.clone() for n, p in learner.loss.named_parameters() if ".module.net." in n}
    assert before
    learner.update(batch)
    sample = learner.replay.sample()
    assert sample["demand"].shape == sample["next", "demand"].shape == (32, 5, 5)
    # Two maps, same positions: different Q-values (the map is an input of the network).
    td = env.reset()
    td["demand"] = torch.zeros_like(td["demand"])
    q0 = learner._greedy(td.clone())
    td["demand"] = torch.ones_like(td["demand"])
    q1 = learner._greedy(td.clone())
    key = "joint_action_value" if agent == "dqn" else ("agents", "action_value")
    assert not torch.allclose(q0[key], q1[key])
    after = dict(learner.loss.named_parameters())
    assert all(not torch.equal(after[n], p) for n, p in before.items())  # trained with the rest


TRACK = """
scenario:
  name: track_1uav
  grid: {nx: 7, ny: 7}
  n_uavs: 1
  hover: true
  channel: {cell_size_m: 10.0, altitude_m: 10.0}
  users:
    model: moving
    motion: waypoint
    speed: 1
    move_every: 2
    clusters:
      - {x: [4, 4], y: [4, 4], p: 1.0}
  episode_length: 40
  test_start: [[7, 1]]
agent: dqn
agents:
  dqn: {epsilon: {start: 1.0, end: 0.05, decay_frames: 100000}}
train: {envs: 64, steps_per_batch: 20, total_frames: 200000, eval_every: 0, progress: false}
eval: {draws: 32, slots: 40, steady_slots: 20}
"""


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_learner_that_sees_the_demand_map_follows_a_moving_user(tmp_path, seed):
    """One user wanders by random waypoint; only the demand map says where it is.

    Without the map the best a policy can do is wait near the middle of the grid; with it, the
    UAV follows the user, which is worth more than a bit per slot at this altitude.
    """
    (tmp_path / "track.yaml").write_text(TRACK)
    steady = {}
    for demand in ("presence", "none"):
        cfg = load_config(
            str(tmp_path / "track.yaml"), [f"seed={seed}", f"scenario.observation.demand={demand}"]
        )
        steady[demand] = Trainer(cfg, tmp_path / demand).run()["test_steady_sum_rate"]
    assert steady["presence"] > steady["none"] + 1.0, steady


def test_without_a_demand_map_the_networks_are_unchanged():
    _, _, plain = build("vdn")
    _, _, other = build("vdn", "tiny_2uav", "agents.vdn.encoder=cnn")
    assert [tuple(p.shape) for p in plain.loss.parameters()] == [
        tuple(p.shape) for p in other.loss.parameters()
    ]


# ----------------------------------------------------------------------------- (5) train.py


# train.py and evaluate.py end to end for every learner: tests/test_registry.py.
