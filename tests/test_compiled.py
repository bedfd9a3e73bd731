"""The compiled one-copy schedule is the torch rules bit for bit (``deepnoma.compiled``).

* ``world.slot`` against ``NomaSimulator.step`` (per-copy streams, one copy): the same cells,
  users, rates and rewards for random moves on every preset whose gains it covers;
* the streams against ``counter_words`` and ``CounterStream``;
* the compiled sequential loops of ``central_q``, ``decentral_q`` and ``independent_q`` against
  the torch ``SequentialLoop`` (the learners' own update at one transition a call): the same
  tables, counters, generator states, env state, rewards and metrics;
* a plain Python loop of the paper's algorithm, fed the same random numbers, against the
  trainer (which runs the compiled loop): the same Q table, exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepnoma import physics
from deepnoma.agents import make_agent
from deepnoma.agents.base import CounterStream
from deepnoma.agents.compiled_loop import CompiledQLoop, compiled_loop_problems, keep_factors
from deepnoma.compiled.streams import counter_word, uniform24
from deepnoma.compiled.world import slot, world_arrays
from deepnoma.config import load_config
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.envs.streams import counter_words, mix64
from deepnoma.training.sequential import SequentialLoop, sequential_loop
from deepnoma.training.trainer import Trainer, make_training_env, run_seeds

PRESETS = ["tiny_1uav", "tiny_2uav", "small_2uav", "paper_2uav", "n4_uav"]
# Every preset the compiled one-copy slot covers (OneCopy.problems is empty), N = 1 to 8.
ONE_COPY_PRESETS = [
    *PRESETS,
    "tiny_2uav_low",
    "small_2uav_det",
    "paper_2uav_decentral",
    "paper_2uav_los",
    "n8_uav",
]


@given(st.integers(0, 2**63 - 1), st.integers(0, 2**40), st.integers(0, 300))
def test_the_compiled_streams_are_counter_words(key_seed, counter, lane):
    key = mix64(torch.tensor([key_seed]))
    words = counter_words(key, torch.tensor([counter]), lane + 1)
    word = counter_word(np.uint64(int(key) % 2**64), np.int64(counter), lane)
    assert np.int64(np.uint64(word).astype(np.int64)) == int(words[0, lane])
    stream = CounterStream(key_seed)
    stream.set_state(torch.tensor([counter]))
    drawn = stream.draw(lane + 1)
    word = np.uint64(counter_word(np.uint64(int(stream.key) % 2**64), np.int64(counter), lane))
    ours = uniform24(word)
    assert np.float32(drawn[lane].item()) == ours
    assert 0.0 <= float(ours) < 1.0


def test_every_preset_is_stepped_by_onecopy_or_refused_with_a_reason():
    from deepnoma.config.presets import available_presets
    from deepnoma.envs.one_copy import OneCopy

    for preset in available_presets():
        sim = NomaSimulator(load_config(preset).scenario, batch_size=1, seeding="per_copy")
        assert (OneCopy.problems(sim) == []) == (preset in ONE_COPY_PRESETS), preset


@pytest.mark.parametrize("preset", ONE_COPY_PRESETS)
@settings(max_examples=25)
@given(seed=st.integers(0, 2**62), moves_seed=st.integers(0, 2**31))
def test_a_compiled_slot_is_the_simulators_step(preset, seed, moves_seed):
    sc = load_config(preset).scenario
    sim = NomaSimulator(sc, batch_size=1, seed=seed, seeding="per_copy")
    world = world_arrays(sim)
    gen = torch.Generator().manual_seed(moves_seed)
    key = np.uint64(int(sim.streams.stream_keys[0]) % 2**64)
    rate = np.empty(sim.n_uavs, dtype=np.float32)
    per_uav = np.empty(sim.n_uavs, dtype=np.float32)
    for _ in range(5):
        moves = torch.randint(sim.n_actions, (1, sim.n_uavs), generator=gen)
        cells = sim.index[0].numpy().astype(np.int64).copy()
        draw = int(sim.streams.draws[0])
        outcome = sim.step(moves)
        users = np.empty(sim.user_cells.shape[0], dtype=np.bool_)
        assoc = np.empty(sim.user_cells.shape[0], dtype=np.int64)
        central, sum_rate, collision = slot(
            world,
            cells,
            moves[0].numpy().astype(np.int64),
            key,
            np.int64(draw),
            rate,
            per_uav,
            users,
            assoc,
        )
        assert cells.tolist() == sim.index[0].tolist()
        assert users.tolist() == outcome.users[0].tolist()
        assert assoc.tolist() == outcome.rewards.assoc[0].tolist()
        r = outcome.rewards
        assert np.float32(central) == r.central[0].numpy()
        assert np.array_equal(rate, r.rate[0].numpy())
        assert np.array_equal(per_uav, r.per_uav[0].numpy())
        assert bool(collision) == bool(r.collision[0])
        assert np.float32(sum_rate) == physics._sum_rate(r.rate)[0].numpy()


def test_the_kept_fraction_is_apply_sequentiallys_own():
    for n, alpha in ((1, 0.3), (2, 0.1), (4, 0.25), (9, 0.7)):
        keep = keep_factors(alpha, n)
        assert keep.shape == (n,)
        assert np.allclose(keep, 1.0 - alpha, rtol=1e-12)
        assert keep[0] == math.exp(math.log1p(-alpha))


def _build(preset, agent, extra, k):
    cfg = load_config(
        preset,
        [
            f"agent={agent}",
            f"agents.{agent}.mode=sequential",
            "train.envs=1",
            f"agents.{agent}.epsilon.decay_frames=300",
            *extra,
        ],
    )
    env = make_training_env(cfg, 7, torch.device("cpu"), batch_size=k)
    if k > 1:
        env.sim.set_copy_seeds(torch.arange(k) * 1000 + 3)
    return cfg, env, make_agent(cfg, env.sim, [11 + i for i in range(k)])


def _run(loop_class, preset, agent, extra, k, batches=6, steps=40):
    _, env, learner = _build(preset, agent, extra, k)
    loop = loop_class(env, learner, steps, 0)
    rewards, metrics = [], []
    for _ in range(batches):
        batch = next(loop)
        rewards.append(batch["next", "reward"].clone())
        metrics.append(loop.metrics)
    states = [learner.state_dict(i) for i in range(k)]
    return states, env.sim.get_state(), torch.cat(rewards, 1), metrics


def _equal(a, b, path=""):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            _equal(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _equal(x, y, f"{path}[{i}]")
    else:
        assert a == b, (path, a, b)


CASES = [
    ("tiny_2uav", "central_q", (), 1),
    ("paper_2uav", "central_q", (), 2),
    ("paper_2uav", "decentral_q", (), 1),
    ("tiny_2uav", "independent_q", (), 2),
    ("small_2uav", "central_q", ("agents.central_q.alpha_schedule=visits",), 1),
    ("small_2uav", "decentral_q", ("agents.decentral_q.dtype=float64",), 2),
    pytest.param(
        "small_2uav",
        "decentral_q",
        ("agents.decentral_q.alpha_schedule=visits", "agents.decentral_q.alpha_power=0.8"),
        1,
        marks=pytest.mark.slow,
    ),
    pytest.param(
        "tiny_1uav", "central_q", ("agents.central_q.dtype=float64",), 2, marks=pytest.mark.slow
    ),
    pytest.param("paper_2uav", "independent_q", (), 1, marks=pytest.mark.slow),
    pytest.param("n4_uav", "independent_q", (), 1, marks=pytest.mark.slow),
]


@pytest.mark.parametrize(("preset", "agent", "extra", "k"), CASES)
def test_the_compiled_loop_is_the_torch_loop_bit_for_bit(preset, agent, extra, k):
    torch_run = _run(SequentialLoop, preset, agent, extra, k)
    compiled_run = _run(CompiledQLoop, preset, agent, extra, k)
    _equal(torch_run[0], compiled_run[0], "learner")
    _equal(torch_run[1], compiled_run[1], "env")
    assert torch.equal(torch_run[2], compiled_run[2])
    _equal(torch_run[3], compiled_run[3], "metrics")


def test_the_trainer_takes_the_compiled_loop_where_it_applies_and_says_why_not():
    _, env, learner = _build("paper_2uav", "central_q", (), 1)
    assert isinstance(sequential_loop(env, learner, 40), CompiledQLoop)
    assert compiled_loop_problems(learner, env.sim) == []
    _, env, learner = _build("paper_2uav", "central_q", ("train.env_seeding=shared",), 1)
    assert isinstance(sequential_loop(env, learner, 40), SequentialLoop)
    assert compiled_loop_problems(learner, env.sim) == [
        "train.env_seeding=shared (the compiled loop draws per-copy streams)"
    ]
    _, env, learner = _build("small_2uav", "linear_sarsa", (), 1)
    assert isinstance(sequential_loop(env, learner, 40), SequentialLoop)


def _plain_central_q(cfg, frames):
    """The paper's centralized algorithm as a plain Python loop over one env copy.

    It draws what a sequential run draws: the copy's per-copy stream (its users, its starts)
    through the simulator, and the exploration numbers of a ``CounterStream`` seeded as the
    learner's; the update is the textbook step with ``1 - alpha`` computed as deepnoma's
    batched rule computes it (``exp(log1p(-alpha))``), in float64.
    """
    env_seed, agent_seed = run_seeds(cfg.seed)
    sim = NomaSimulator(cfg.scenario, batch_size=1, seed=env_seed, seeding="per_copy")
    sim.reset()  # the trainer's loop starts from one more reset, as a collector does
    a_cfg = cfg.agent_config
    g, n, a = sim.n_cells, sim.n_uavs, sim.n_actions
    q = torch.full((g**n, a**n), a_cfg.init_q, dtype=torch.float64)
    allowed = sim.allowed  # [G, A]
    stream = CounterStream(agent_seed)
    keep = math.exp(math.log1p(-a_cfg.alpha))
    from deepnoma.schedules import epsilon_at

    def joint_allowed(cells):
        return [
            all(bool(allowed[cells[i], (j // a ** (n - 1 - i)) % a]) for i in range(n))
            for j in range(a**n)
        ]

    for frame in range(frames):
        cells = sim.index[0].tolist()
        s = sum(c * g ** (n - 1 - i) for i, c in enumerate(cells))
        eps = epsilon_at(a_cfg.epsilon, frame)
        u = stream.draw(n + 1)
        if u[n].item() < np.float32(eps):
            moves = []
            for i in range(n):
                options = [m for m in range(a) if allowed[cells[i], m]]
                moves.append(options[int(np.float32(u[i].item()) * np.float32(len(options)))])
        else:
            ok = joint_allowed(cells)
            best = max(range(a**n), key=lambda j: (ok[j], q[s, j].item(), -j))
            moves = [(best // a ** (n - 1 - i)) % a for i in range(n)]
        out = sim.step(torch.tensor([moves]))
        r = float(out.rewards.central[0])
        nxt = sim.index[0].tolist()
        s2 = sum(c * g ** (n - 1 - i) for i, c in enumerate(nxt))
        ok2 = joint_allowed(nxt)
        target = r + a_cfg.gamma * max(q[s2, j].item() for j in range(a**n) if ok2[j])
        j = sum(m * a ** (n - 1 - i) for i, m in enumerate(moves))
        q[s, j] = keep * q[s, j].item() + a_cfg.alpha * target
        if bool(out.truncated[0]):
            sim.reset()
    return q


@pytest.mark.parametrize("preset", ["tiny_2uav", "paper_2uav"])
def test_the_trainer_runs_the_papers_algorithm_step_for_step(tmp_path, preset):
    frames = 400
    cfg = load_config(
        preset,
        [
            "agents.central_q.mode=sequential",
            "agents.central_q.dtype=float64",
            "agents.central_q.epsilon.decay_frames=300",
            "train.envs=1",
            f"train.total_frames={frames}",
            "train.eval_every=0",
            "train.progress=false",
        ],
    )
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.run()
    assert torch.equal(trainer.agent.q[0], _plain_central_q(cfg, frames))


@settings(max_examples=40)
@given(
    st.integers(0, 10**9),
    st.integers(1, 10**8),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    st.sampled_from(["linear", "exponential"]),
)
def test_the_loops_epsilons_are_epsilon_at_of_each_slot(frames, decay, start, end, kind):
    from deepnoma.config.schema import EpsilonSchedule
    from deepnoma.schedules import epsilon_at

    start, end = max(start, end), min(start, end)
    if kind == "exponential":
        end = max(end, 1e-3)
        start = max(start, end)
    schedule = EpsilonSchedule(start=start, end=end, decay_frames=decay, kind=kind)

    class Stub:  # what _epsilons reads of a loop
        pass

    loop = Stub()
    loop.frames = frames
    loop.agent = Stub()
    loop.agent.cfg = Stub()
    loop.agent.cfg.epsilon = schedule
    got = CompiledQLoop._epsilons(loop, 50)
    assert got.tolist() == [epsilon_at(schedule, frames + i) for i in range(50)]


def _same_view(sim, engine):
    """OneCopy's buffers hold the simulator's masks, positions and observations now."""
    out = engine.buffers
    assert np.array_equal(out.masks, sim.action_mask()[0].numpy().astype(np.int8))
    assert np.array_equal(out.positions, sim.positions()[0].numpy())
    assert np.array_equal(out.observations, sim.agent_observations()[0].numpy())


@pytest.mark.parametrize("preset", ONE_COPY_PRESETS)
@settings(max_examples=10)
@given(seed=st.integers(0, 2**62), moves_seed=st.integers(0, 2**31), fixed_start=st.booleans())
def test_one_copy_steps_as_the_simulator_through_episodes(preset, seed, moves_seed, fixed_start):
    from deepnoma.envs.one_copy import OneCopy

    sc = load_config(preset).scenario
    start = [[i + 1, 1] for i in range(sc.n_uavs)] if fixed_start else None
    fast = NomaSimulator(sc, batch_size=1, seed=seed, seeding="per_copy", start_cells=start)
    slow = NomaSimulator(sc, batch_size=1, seed=seed, seeding="per_copy", start_cells=start)
    assert OneCopy.problems(fast) == []
    engine = OneCopy(fast)
    gen = torch.Generator().manual_seed(moves_seed)
    for _ in range(2 * sc.episode_length + 3):
        moves = torch.randint(sc.n_actions, (1, sc.n_uavs), generator=gen)
        central, sum_rate, collision, truncated = engine.step(
            moves[0].numpy().astype(np.int64), False, "test"
        )
        theirs = slow.step(moves)
        r, out = theirs.rewards, engine.buffers
        assert central == float(r.central[0]) and sum_rate == float(r.sum_rate[0])
        assert np.array_equal(out.per_uav, r.per_uav[0].numpy())
        assert np.array_equal(out.rate, r.rate[0].numpy())
        assert out.users.tolist() == theirs.users[0].tolist()
        assert out.assoc.tolist() == r.assoc[0].tolist()
        assert out.invalid.tolist() == theirs.invalid[0].tolist()
        assert collision == bool(r.collision[0])
        assert truncated == bool(theirs.truncated[0])
        _same_view(slow, engine)
        if truncated:
            shared = engine.reset()
            slow.reset()
            assert shared == bool(physics.shared_cells(slow.index).any())
            assert not out.users.any() and (out.assoc == -1).all() and not out.invalid.any()
            assert not out.rate.any() and not out.per_uav.any()
            _same_view(slow, engine)
        _equal(fast.get_state(), slow.get_state(), "state")
        assert (fast.ended() is None) == (slow.ended() is None)


def test_host_state_views_the_simulator_tensors_after_every_assignment():
    """The host views share memory with the live tensors, whatever assigned them last."""
    sc = load_config("tiny_2uav").scenario
    sim = NomaSimulator(sc, batch_size=1, seed=0, seeding="per_copy")

    def same_memory():
        cells, keys, draws, slots = sim.host_state()
        for view, tensor in zip(
            (cells, keys, draws, slots),
            (sim.index, sim.streams.stream_keys, sim.streams.draws, sim.slot),
            strict=True,
        ):
            assert np.shares_memory(view, tensor.numpy()), "a stale host view"

    same_memory()
    saved = sim.get_state()
    for act in (
        lambda: sim.step(torch.zeros(1, sc.n_uavs, dtype=torch.long)),
        lambda: sim.reset(),
        lambda: sim.seed(5),
        lambda: sim.set_state(saved),
        lambda: setattr(sim, "index", torch.zeros(1, sc.n_uavs, dtype=torch.long)),
        lambda: setattr(sim, "slot", torch.zeros(1, dtype=torch.long)),
        lambda: sim.streams.set_draws(torch.tensor([7])),
        lambda: sim.streams.set_copy_seeds(torch.tensor([3])),
    ):
        act()
        same_memory()
    shared = NomaSimulator(sc, batch_size=1, seed=0)
    with pytest.raises(ValueError, match="per_copy"):
        shared.host_state()


def _same_output(a, b, path=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            _same_output(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_output(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b), path
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


@pytest.mark.parametrize("joint_action", ["multi_discrete", "discrete"])
@pytest.mark.parametrize("preset", ["tiny_1uav", "tiny_2uav", "paper_2uav", "n4_uav", "n8_uav"])
def test_the_gymnasium_face_steps_through_onecopy_as_through_the_simulator(preset, joint_action):
    from deepnoma.envs.gym_env import UavNomaGymEnv

    if joint_action == "discrete" and preset in ("n4_uav", "n8_uav"):
        pytest.skip("4^N joint actions: the discrete form is covered on one and two UAVs")
    fast = UavNomaGymEnv(preset, joint_action=joint_action)
    slow = UavNomaGymEnv(preset, joint_action=joint_action)
    slow._fast = None  # the simulator's own step
    assert fast._fast is not None
    fast.action_space.seed(0)
    for seed in (3, 4):
        _same_output(fast.reset(seed=seed), slow.reset(seed=seed))
        for _ in range(fast.scenario.episode_length):
            action = fast.action_space.sample()
            out_fast, out_slow = fast.step(action), slow.step(action)
            _same_output(out_fast, out_slow)
            _same_output(vars(fast._last), vars(slow._last), "last slot")
        assert out_fast[3]  # truncated at the episode's end


def test_the_gymnasium_face_refuses_a_masked_move_in_strict_mode_without_moving():
    from deepnoma.envs.gym_env import UavNomaGymEnv
    from deepnoma.errors import ActionError

    env = UavNomaGymEnv("tiny_2uav", strict=True, start_cells=[[1, 1], [5, 5]])
    env.reset(seed=0)
    before = env.sim.get_state()
    with pytest.raises(ActionError, match=r"UAV 0 at cell \(1, 1\) chose action 0 \(left\)"):
        env.step(np.array([0, 0]))  # left from x = 1 leaves the grid
    _equal(before, env.sim.get_state(), "state")


@pytest.mark.parametrize("preset", ["tiny_1uav", "tiny_2uav", "paper_2uav", "n4_uav", "n8_uav"])
def test_the_pettingzoo_face_steps_through_onecopy_as_through_the_simulator(preset):
    from deepnoma.envs.pettingzoo_env import UavNomaParallelEnv

    fast, slow = UavNomaParallelEnv(preset), UavNomaParallelEnv(preset)
    slow._fast = None  # the simulator's own step
    assert fast._fast is not None
    rng = np.random.default_rng(0)
    for seed in (3, 4):
        _same_output(fast.reset(seed=seed), slow.reset(seed=seed))
        while fast.agents:
            actions = {a: int(rng.integers(fast.sim.n_actions)) for a in fast.agents}
            _same_output(fast.step(actions), slow.step(actions))
            assert fast.agents == slow.agents
        _same_output(fast.state(), slow.state())


@pytest.mark.parametrize("keys", ["full", "lean"])
@pytest.mark.parametrize("preset", ["tiny_2uav", "paper_2uav", "n4_uav"])
def test_the_torchrl_env_at_one_copy_steps_through_onecopy_as_through_the_simulator(preset, keys):
    from torchrl.envs.utils import check_env_specs

    from deepnoma.envs.torchrl_env import UavNomaEnv

    def make():
        return UavNomaEnv(preset, batch_size=1, seed=3, seeding="per_copy", keys=keys)

    fast, slow = make(), make()
    slow._one_copy = None  # the simulator's own step
    assert fast._one_copy is not None
    check_env_specs(fast)
    fast.set_seed(3), slow.set_seed(3)
    sc = fast.scenario
    gen = torch.Generator().manual_seed(0)
    root_fast, root_slow = fast.reset(), slow.reset()
    kept = []  # what a collector keeps: later steps must not change it
    for _ in range(2 * sc.episode_length + 3):
        action = torch.randint(sc.n_actions, (1, sc.n_uavs), generator=gen)
        root_fast["agents", "action"], root_slow["agents", "action"] = action, action.clone()
        out_fast, root_fast = fast.step_and_maybe_reset(root_fast)
        out_slow, root_slow = slow.step_and_maybe_reset(root_slow)
        torch.testing.assert_close(out_fast.to_dict(), out_slow.to_dict(), rtol=0, atol=0)
        torch.testing.assert_close(root_fast.to_dict(), root_slow.to_dict(), rtol=0, atol=0)
        kept.append((out_fast, out_fast.clone().to_dict(), out_slow))
    for out_fast, at_the_time, out_slow in kept:
        torch.testing.assert_close(out_fast.to_dict(), at_the_time, rtol=0, atol=0)
        torch.testing.assert_close(out_fast.to_dict(), out_slow.to_dict(), rtol=0, atol=0)
    _equal(fast.sim.get_state(), slow.sim.get_state(), "state")


def test_the_torchrl_env_at_one_copy_refuses_a_masked_move_in_strict_mode_without_moving():
    from deepnoma.envs.torchrl_env import UavNomaEnv
    from deepnoma.errors import ActionError

    env = UavNomaEnv(
        "tiny_2uav", batch_size=1, strict=True, seeding="per_copy", start_cells=[[1, 1], [5, 5]]
    )
    assert env._one_copy is not None
    root = env.reset()
    before = env.sim.get_state()
    root["agents", "action"] = torch.tensor([[0, 0]])  # left from x = 1 leaves the grid
    with pytest.raises(ActionError, match=r"UAV 0 at cell \(1, 1\) chose action 0 \(left\)"):
        env.step(root)
    _equal(before, env.sim.get_state(), "state")
