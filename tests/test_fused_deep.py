"""The deep learners' vmapped ensembles (``train.fuse_networks``): K seeds' networks as one."""

import importlib.util
from pathlib import Path

import pytest
import torch
from tensordict import TensorDictBase
from test_registry import NEAR, PRESET, RUN, SEEDS, budget, tiny_optimum

from deepnoma.agents import AGENTS, StackedPolicy, unregister_agent
from deepnoma.agents.dqn import DQN
from deepnoma.agents.fused_deep import FusedDeepQ, StackedModule
from deepnoma.agents.vdn import VDN
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.training.stacked import StackedTrainer
from deepnoma.training.trainer import probed_collector

K, B, T = 3, 8, 5

# A first update's rounding: batched products and reductions against one seed's.
RTOL = 1e-5

CASES = [
    ("dqn", ()),
    (
        "dqn",
        (
            "agents.dqn.dueling=true",
            "agents.dqn.n_steps=3",
            "agents.dqn.target_update=hard",
            "agents.dqn.hard_update_interval=3",
        ),
    ),
    ("idqn", ("agents.idqn.reward=per_uav", "agents.idqn.n_steps=2")),
    ("vdn", ("scenario.observation.demand=presence", "agents.vdn.encoder=cnn")),
    ("qmix", ("agents.qmix.max_grad_norm=null",)),
]


def _config(name: str, *extra: str):
    return load_config(
        "tiny_2uav",
        [
            f"agent={name}",
            f"agents.{name}.learning_starts=0",
            f"agents.{name}.updates_per_batch=1",
            f"agents.{name}.batch_size=32",
            *extra,
        ],
    )


def make_agent(cfg, sim, seed):
    """One seed's deep learner itself (a ``SeedLearner``), as the ensemble's members are."""
    return AGENTS[cfg.agent](cfg.agent_config, sim, seed)


def _batches(cfg, policy, generators, n: int, device: str = "cpu"):
    env = UavNomaEnv(cfg.scenario, batch_size=K * B, seed=1, device=device)
    collector = probed_collector(env, policy, K * B * T, generators)
    try:
        return [b.clone() for b, _ in zip(collector, range(n), strict=False)]
    finally:
        collector.shutdown()


def _agree(ours: dict, alone: dict, atol: float, first: bool) -> None:
    """A fused member's state against its twin's: weights within ``atol``, the rest within
    rounding after a first update (1e-2 of their scale after later ones), exact state equal."""
    _close(ours["loss"], alone["loss"], "loss", atol=atol)
    rest = [k for k in ours if k != "loss"]
    _close({k: ours[k] for k in rest}, {k: alone[k] for k in rest}, rtol=RTOL if first else 1e-2)


def _in_turn(learners):
    return StackedPolicy([learner.policy for learner in learners], B)


def _close(a, b, path: str = "", rtol: float = RTOL, atol: float | None = None) -> None:
    """Assert two learner states equal: floats within ``rtol`` of each tensor's largest
    magnitude, or within ``atol`` when given; everything else exactly."""
    if isinstance(a, TensorDictBase):  # the n-step window
        _close(a.to_dict(), b.to_dict(), path, rtol, atol)
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            _close(a[key], b[key], f"{path}.{key}", rtol, atol)
    elif isinstance(a, torch.Tensor) and a.is_floating_point() and a.numel():
        bound = rtol * float(b.abs().max()) if atol is None else atol
        assert float((a - b).abs().max()) <= max(bound, 1e-12), path
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path  # generator states, counts, replay indices
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]", rtol, atol)
    else:
        assert a == b, path


@pytest.mark.parametrize(("name", "extra"), CASES)
def test_an_ensemble_acts_and_updates_as_each_seed_alone_within_rounding(name, extra):
    check_ensemble_against_twins(name, extra, "cpu")


def check_ensemble_against_twins(name: str, extra: tuple[str, ...], device: str) -> None:
    """K fused members against K twins alone, on ``device`` (tests/test_gpu.py: CUDA)."""
    cfg = _config(name, *extra)
    env = UavNomaEnv(cfg.scenario, batch_size=K * B, seed=1, device=device)
    members = [make_agent(cfg, env.sim, seed) for seed in range(K)]
    twins = [make_agent(cfg, env.sim, seed) for seed in range(K)]
    assert type(members[0]).ensemble(members, B) is None  # not bit-identical: only on request
    fused = type(members[0]).ensemble(members, B, exact=False)
    assert isinstance(fused, FusedDeepQ)
    for m in members + twins:
        m.set_progress(int(0.4 * cfg.agent_config.epsilon.decay_frames))  # both branches
    # The ensemble's greedy values equal the twins' within rounding, which decides no argmax
    # here: the same actions, so the same exploration draws and the same batches.
    ours = _batches(cfg, fused.policy, [g for m in members for g in m.generators()], 2)
    theirs = _batches(
        cfg,
        StackedPolicy([t.policy for t in twins], B),
        [g for t in twins for g in t.generators()],
        2,
    )
    for a, b in zip(ours, theirs, strict=True):
        assert torch.equal(a["agents", "action"], b["agents", "action"])
        assert torch.equal(a["next", "reward"], b["next", "reward"])
    # The first update's loss and gradient (Adam's first moments are its multiples) agree
    # within rounding. Adam divides each step by the gradient's magnitude, so where a
    # gradient element is a cancellation near zero its rounding moves the step by up to a
    # step size: the weights agree within one step (lr) per update. What is not rounded (the
    # replay contents, every generator, the counters) stays equal.
    lr = cfg.agent_config.lr
    for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
        metrics = fused.update(a)
        for j, twin in enumerate(twins):
            alone = twin.update(b[j * B : (j + 1) * B])
            assert metrics[j].keys() == alone.keys()
            for key in alone:
                assert metrics[j][key] == pytest.approx(alone[key], rel=1e-4, abs=1e-6), key
            _agree(members[j].state_dict(), twin.state_dict(), (i + 1) * lr, i == 0)
    # The members really learned, each its own.
    fresh = make_agent(cfg, env.sim, 0).state_dict()["loss"]
    assert any(not torch.equal(fresh[k], v) for k, v in members[0].state_dict()["loss"].items())


def test_a_member_saves_only_its_own_slice_and_resumes_alone():
    cfg = _config("vdn")
    env = UavNomaEnv(cfg.scenario, batch_size=K * B, seed=1)
    members = [make_agent(cfg, env.sim, seed) for seed in range(K)]
    fused = VDN.ensemble(members, B, exact=False)
    for batch in _batches(cfg, fused.policy, [g for m in members for g in m.generators()], 2):
        fused.update(batch)
    state = members[1].state_dict()
    for part in ("loss", "optimizer"):
        tensors = []

        def walk(x, out=tensors):
            if isinstance(x, torch.Tensor):
                out.append(x)
            elif isinstance(x, dict):
                for v in x.values():
                    walk(v)

        walk(state[part])
        assert tensors
        assert all(t.untyped_storage().nbytes() == t.nbytes for t in tensors), part
    # Its saved state is a learner's: an ordinary one loads it and holds the same values.
    alone = make_agent(cfg, env.sim, 1)
    alone.load_state_dict(state)
    _close(alone.state_dict(), state)
    assert alone.gradient_steps == members[1].gradient_steps > 0


def test_a_restored_stack_fuses_from_each_members_own_state():
    # Resuming a stack restores every member first (weights, targets, Adam moments), then
    # fuses: the ensemble must start from those, not from its construction's copies.
    cfg = _config("qmix", "agents.qmix.target_update=hard", "agents.qmix.hard_update_interval=3")
    env = UavNomaEnv(cfg.scenario, batch_size=K * B, seed=1)
    twins = [make_agent(cfg, env.sim, seed) for seed in range(K)]
    batches = _batches(
        cfg,
        StackedPolicy([t.policy for t in twins], B),
        [g for t in twins for g in t.generators()],
        3,
    )
    for j, twin in enumerate(twins):  # trained alone for a while, then checkpointed
        twin.update(batches[0][j * B : (j + 1) * B])
        twin.update(batches[1][j * B : (j + 1) * B])
    saved = [t.state_dict() for t in twins]
    members = [make_agent(cfg, env.sim, seed) for seed in range(K)]
    for member, state in zip(members, saved, strict=True):
        member.load_state_dict(state)
    fused = type(members[0]).ensemble(members, B, exact=False)
    for j, member in enumerate(members):
        _close(member.state_dict(), saved[j])  # fusing changed no member
    fused.update(batches[2])
    # The trainer's order: the ensemble is built first, then each member restored into it.
    late = [make_agent(cfg, env.sim, seed) for seed in range(K)]
    ensemble = type(late[0]).ensemble(late, B, exact=False)
    for j, state in enumerate(saved):
        ensemble.load_state_dict(state, j)
        _close(ensemble.state_dict(j), state)
    ensemble.update(batches[2])
    for j, twin in enumerate(twins):  # had it started elsewhere, the weights would be far off
        twin.update(batches[2][j * B : (j + 1) * B])
        _agree(members[j].state_dict(), twin.state_dict(), cfg.agent_config.lr, first=False)
        _agree(ensemble.state_dict(j), twin.state_dict(), cfg.agent_config.lr, first=False)


def test_only_what_the_ensemble_calls_may_be_customized():
    cfg = _config("dqn")
    env = UavNomaEnv(cfg.scenario, batch_size=4, seed=0)

    class WiderInput(DQN):  # a new _loss_input is what the ensemble calls: it fuses
        def _loss_input(self, sample):
            return super()._loss_input(sample)

    class OwnUpdate(DQN):  # its own update would be bypassed: it does not
        def update(self, batch):
            return super().update(batch)

    assert WiderInput.ensemble(
        [WiderInput(cfg.agent_config, env.sim, s) for s in range(2)], 2, False
    )
    assert (
        OwnUpdate.ensemble([OwnUpdate(cfg.agent_config, env.sim, s) for s in range(2)], 2, False)
        is None
    )
    mixed = [DQN(cfg.agent_config, env.sim, 0), WiderInput(cfg.agent_config, env.sim, 1)]
    assert DQN.ensemble(mixed, 2, exact=False) is None


def test_a_stacked_module_runs_each_copy_on_its_own_slice():
    nets = [torch.nn.Sequential(torch.nn.Linear(3, 5), torch.nn.Tanh()) for _ in range(4)]
    stacked = StackedModule(nets)
    x = torch.randn(4, 7, 3)
    out = stacked(x)
    for k, net in enumerate(nets):
        torch.testing.assert_close(out[k], net(x[k]))
    assert sum(p.numel() for p in stacked.parameters()) == 4 * (3 * 5 + 5)  # no template


@pytest.fixture(scope="module")
def optimum() -> float:
    return tiny_optimum()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["dqn", "idqn", "vdn", "qmix"])
def test_a_fused_stack_learns_the_tiny_optimum_on_its_seeds(tmp_path, name, optimum):
    # Learning, not only agreement: tests/test_registry.py's problem and budget, its three
    # seeds trained as one vmapped stack, every seed's greedy policy near the optimum.
    stack = [f"train.seeds={len(SEEDS)}", "train.env_seeding=per_copy", "train.fuse_networks=true"]
    cfg = load_config(PRESET, [f"agent={name}", f"seed={SEEDS[0]}", *stack, *RUN, *budget(name)])
    trainer = StackedTrainer(cfg, [tmp_path / f"s{s}" for s in SEEDS])
    results = trainer.run()
    assert isinstance(trainer.agent, FusedDeepQ)
    got = [m["test_steady_sum_rate"] for m in results]
    # Drifted from their runs alone, the seeds may settle elsewhere than alone: each near
    # the optimum, most on it (test_registry.py's allowance for its learners).
    assert all(g >= NEAR * optimum for g in got), (got, optimum)
    assert sum(g >= optimum - 0.01 for g in got) >= len(SEEDS) - 1, (got, optimum)


def test_a_plugin_deep_learner_fuses_as_written():
    # examples/plugin_deep_learner.py is a DeepQLearner of its own _build (a network per UAV,
    # vmapped inside over the UAVs): it fuses with no code of its own, nested vmap and all.
    path = Path(__file__).resolve().parents[1] / "examples" / "plugin_deep_learner.py"
    spec = importlib.util.spec_from_file_location("plugin_deep_learner", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # registers idqn_own
    try:
        check_ensemble_against_twins("idqn_own", (), "cpu")
    finally:
        unregister_agent("idqn_own")
