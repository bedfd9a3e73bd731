import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.collectors import Collector

from deepnoma import grid
from deepnoma.actions import (
    from_digits,
    joint_action_mask,
    joint_actions,
    joint_state_mask,
    split_joint_actions,
    to_digits,
)
from deepnoma.agents import (
    CentralQ,
    DecentralQ,
    IndependentQ,
    JointVisitCounter,
    decentral_q,
    make_agent,
)
from deepnoma.agents.central_q import joint_greedy
from deepnoma.agents.tabular_ops import (
    RowMaxTables,
    apply_sequentially,
    masked_argmax,
    masked_max,
    masked_max_argmax,
    occurrence_rank,
    stable_sort,
)
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles import oracle_vi
from deepnoma.test_scenario import run_test
from deepnoma.training.trainer import Trainer, probed_collector, run_seeds


def sequential_loop(table, index, target, alpha):
    out = table.clone()
    for i, t in zip(index.tolist(), target.tolist(), strict=True):
        out[i] += alpha * (t - out[i])
    return out


@given(
    st.lists(st.integers(0, 5), min_size=1, max_size=40),
    st.floats(0.01, 1.0),
    st.integers(0, 1000),
)
def test_batched_update_equals_the_sequential_loop_for_fixed_targets(index, alpha, seed):
    g = torch.Generator().manual_seed(seed)
    table = torch.randn(6, generator=g, dtype=torch.float64)
    index = torch.tensor(index)
    target = torch.randn(len(index), generator=g, dtype=torch.float64) * 50
    expected = sequential_loop(table, index, target, alpha)
    apply_sequentially(table, index, target, alpha)
    assert torch.allclose(table, expected, rtol=1e-10, atol=1e-9)


def test_repeats_do_not_multiply_the_step_size():
    table = torch.zeros(1, dtype=torch.float64)
    apply_sequentially(table, torch.zeros(30, dtype=torch.long), torch.full((30,), 10.0), 0.5)
    # 30 sequential steps of size 0.5 towards 10: 10 * (1 - 0.5^30); scatter-add would give 150.
    assert table.item() == pytest.approx(10 * (1 - 0.5**30))


def test_occurrence_rank_counts_earlier_equal_keys():
    rank, unique, inverse = occurrence_rank(torch.tensor([7, 3, 7, 7, 3, 9]))
    assert rank.tolist() == [0, 0, 1, 2, 1, 0]
    assert unique[inverse].tolist() == [7, 3, 7, 7, 3, 9]


@given(st.lists(st.integers(0, 50), min_size=1, max_size=200), st.sampled_from([None, 51, 2**31]))
def test_occurrence_rank_is_a_sequential_count_and_torch_unique(keys, bound):
    k = torch.tensor(keys)
    rank, unique, inverse = occurrence_rank(k, bound)
    seen: dict[int, int] = {}
    expected = []
    for key in keys:
        expected.append(seen.get(key, 0))
        seen[key] = seen.get(key, 0) + 1
    assert rank.tolist() == expected
    ref_unique, ref_inverse = torch.unique(k, return_inverse=True)
    assert torch.equal(unique, ref_unique) and torch.equal(inverse, ref_inverse)
    values, order = stable_sort(k, bound)
    ref = torch.sort(k, stable=True)
    assert torch.equal(values, ref.values) and torch.equal(order, ref.indices)


@given(
    st.lists(st.integers(0, 2**15 - 1) | st.integers(2**15 - 40, 2**15 - 1), max_size=300),
    st.sampled_from([2**15, 2**15 + 1, 2**31, None]),
)
def test_the_narrowed_stable_sort_is_torchs_stable_sort(keys, bound):
    # Keys under 2^15 sort as int16 copies, under 2^31 as int32: the same values and order.
    k = torch.tensor(keys, dtype=torch.int64)
    values, order = stable_sort(k, bound)
    ref = torch.sort(k, stable=True)
    assert values.dtype == torch.int64
    assert torch.equal(values, ref.values) and torch.equal(order, ref.indices)


@given(
    st.lists(st.integers(0, 29), min_size=1, max_size=120),
    st.integers(1, 3),
    st.integers(0, 1000),
)
def test_dense_counting_gives_the_sorted_paths_bits(keys, k, seed):
    # A key range small against the keys is counted by bincount over the range instead of
    # unique_consecutive and repeat_interleave; every result must be the same, bit for bit.
    from deepnoma.agents import tabular_ops

    g = torch.Generator().manual_seed(seed)
    index = torch.tensor(keys * k).view(k, -1) + 30 * torch.arange(k).unsqueeze(-1)  # [K, M]
    table = torch.randn(30 * k, generator=g)
    target = torch.randn(index.shape, generator=g) * 50
    counts = torch.randint(0, 4, (30 * k,), generator=g)
    steps = torch.rand(index.shape, generator=g, dtype=torch.float64) * 0.9 + 0.05
    results = {}
    for ratio in (0, 10**6):  # never dense, always dense
        tabular_ops._DENSE_RATIO = ratio
        try:
            t, c, v = table.clone(), counts.clone(), counts.clone()
            written = apply_sequentially(t, index, target, steps, 30)
            results[ratio] = (
                t,
                written,
                c,
                tabular_ops.count_in_order(c, index.view(-1)),
                tabular_ops.visit_step_sizes(v, index, 0.5, 0.7, 0.01),
                v,
                *tabular_ops.unique_counts(index.view(-1), 30 * k),
                *occurrence_rank(index.view(-1), 30 * k),
            )
        finally:
            tabular_ops._DENSE_RATIO = 4
    for x, y in zip(results[0], results[10**6], strict=True):
        assert x.dtype == y.dtype and torch.equal(x, y)


def test_joint_action_encoding_round_trips_and_masks_are_products():
    a = torch.tensor([[1, 3], [0, 2]])
    j = joint_actions(a, 4)
    assert j.tolist() == [1 * 4 + 3, 2]
    assert torch.equal(split_joint_actions(j, 2, 4), a)
    mask = torch.tensor([[[True, False, True, False], [False, True, True, True]]])
    jm = joint_action_mask(mask)[0]
    for k in range(16):
        a1, a2 = divmod(k, 4)
        assert jm[k].item() == (mask[0, 0, a1] and mask[0, 1, a2]).item()


@given(st.integers(1, 4), st.integers(2, 300), st.integers(0, 10**6))
def test_digits_encode_as_their_radix_sum_and_decode_back(n, base, seed):
    digits = torch.randint(0, base, (5, 3, n), generator=torch.Generator().manual_seed(seed))
    value = from_digits(digits, base)
    expected = sum(digits[..., i] * base ** (n - 1 - i) for i in range(n))
    assert value.dtype == torch.int64 and torch.equal(value, expected)
    assert torch.equal(
        from_digits(digits.to(torch.int8 if base <= 128 else torch.int16), base), value
    )
    assert torch.equal(to_digits(value, n, base), digits)


def one_transition(cfg, start, actions, seed=0):
    env = UavNomaEnv(cfg.scenario, batch_size=1, seed=seed, start_cells=start, dtype=torch.float64)
    td = env.reset()
    td["agents", "action"] = torch.tensor([actions])
    return env.step(td).unsqueeze(1)  # [B=1, T=1]


def test_one_central_update_equals_a_hand_computation():
    cfg = load_config(
        "small_2uav",
        [
            "agents.central_q.alpha=0.25",
            "agents.central_q.gamma=0.8",
            "agents.central_q.dtype=float64",
        ],
    )
    sim = NomaSimulator(cfg.scenario, 1)
    agent = CentralQ(cfg.agent_config, sim, 0)
    agent.q.uniform_(0, 10, generator=torch.Generator().manual_seed(3))
    agent.load_state_dict(agent.state_dict())  # the row tables follow the values set by hand
    q0 = agent.q[0].clone()
    batch = one_transition(cfg, [[2, 2], [4, 2]], [grid.LEFT, grid.RIGHT])
    agent.update(batch)
    s = 1 * 18 + 4  # (2,2) -> index 4? recompute from cells below
    s = (2 - 1) * 3 + (2 - 1), (4 - 1) * 3 + (2 - 1)
    s = s[0] * 18 + s[1]
    a = grid.LEFT * 4 + grid.RIGHT
    s2 = ((1 - 1) * 3 + 1) * 18 + (5 - 1) * 3 + 1
    r = batch["next", "reward"].item()
    # From (1,2) the left move is impossible; from (5,2) all moves are possible.
    allowed = [a1 != grid.LEFT for a1 in range(4) for _ in range(4)]
    best = max(q0[s2, k].item() for k in range(16) if allowed[k])
    expected = q0[s, a].item() + 0.25 * (r + 0.8 * best - q0[s, a].item())
    assert agent.q[0, s, a].item() == pytest.approx(expected, rel=1e-12)
    changed = (agent.q[0] != q0).nonzero().tolist()
    assert changed == [[s, a]]


def test_decentral_counts_and_eq21_scaling_match_a_hand_worked_sequence():
    cfg = load_config(
        "small_2uav",
        [
            "agent=decentral_q",
            "agents.decentral_q.gamma=0.0",
            "agents.decentral_q.alpha=1.0",
            "agents.decentral_q.dtype=float64",
        ],
    )
    sim = NomaSimulator(cfg.scenario, 1)
    agent = DecentralQ(cfg.agent_config, sim, 0)
    # Next joint states of a made-up sequence: (A, B), (A, C), (A, B), (D, B).
    A, B, C, D = 0, 5, 9, 3
    s2 = torch.tensor([[[A, B], [A, C], [A, B], [D, B]]])  # [K = 1, M, N]
    r = torch.ones(1, 4, 2, dtype=torch.float64)
    pairs = s2 + torch.tensor([0, sim.n_cells])  # member 0's (UAV, cell) rows
    scaled = agent._scaled_rewards(r, s2, pairs)[0]
    # F_1(s1', s2') / sum_s F_1(s1', s): 1/1, 1/2, 2/3, 1/1 for UAV 1;
    # F_2(s2', s1') / sum_s F_2(s2', s): 1/1, 1/1, 2/2, 1/3 for UAV 2.
    assert scaled[:, 0].tolist() == pytest.approx([1, 1 / 2, 2 / 3, 1])
    assert scaled[:, 1].tolist() == pytest.approx([1, 1, 1, 1 / 3])
    assert agent.marginal[0, 0, A].item() == 3 and agent.marginal[0, 1, B].item() == 3


def test_decentral_update_uses_the_scaled_reward_and_independent_does_not():
    overrides = ["agents.{0}.gamma=0.0", "agents.{0}.alpha=1.0", "agents.{0}.dtype=float64"]
    out = {}
    for cls in (DecentralQ, IndependentQ):
        cfg = load_config(
            "small_2uav", [o.format(cls.name) for o in overrides] + [f"agent={cls.name}"]
        )
        agent = cls(cfg.agent_config, NomaSimulator(cfg.scenario, 1), 0)
        batch = one_transition(cfg, [[2, 2], [4, 2]], [grid.UP, grid.UP])
        agent.update(batch)
        s1, s2 = (2 - 1) * 3 + 1, (4 - 1) * 3 + 1
        out[cls.name] = (
            agent.q[0, 0, s1, grid.UP].item(),
            agent.q[0, 1, s2, grid.UP].item(),
            batch["next", "agents", "reward"][0, 0, :, 0].tolist(),
        )
    # A first visit has F = sum F = 1: the scaled reward equals the reward (alpha=1, gamma=0).
    assert out["decentral_q"][:2] == pytest.approx(out["decentral_q"][2])
    assert out["independent_q"][:2] == pytest.approx(out["independent_q"][2])


@given(
    st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3)), min_size=1, max_size=60),
    st.integers(1, 7),
)
def test_sparse_counter_equals_dense(pairs, chunk):
    dense, sparse = JointVisitCounter(4, 2), JointVisitCounter(4, 2)
    sparse.dense = False
    sparse.counts = torch.zeros(0, dtype=torch.long)
    cells = torch.tensor(pairs)
    for start in range(0, len(pairs), chunk):
        part = cells[start : start + chunk].unsqueeze(0)  # one member
        assert torch.equal(dense.add(part), sparse.add(part))
    assert dense.seen(0) == sparse.seen(0) == len(set(pairs))
    # Two members count apart, each as it counts alone.
    both = JointVisitCounter(4, 2, members=2)
    twin = JointVisitCounter(4, 2)
    stacked = both.add(torch.stack([cells, cells.flip(0)]))
    assert torch.equal(stacked[1], twin.add(cells.flip(0).unsqueeze(0))[0])
    assert torch.equal(both.state_dict(1)["counts"], twin.state_dict()["counts"])


def test_sparse_counter_memory_grows_with_visits_not_joint_space():
    counter = JointVisitCounter(800, 4)  # n4_uav: 800^4 = 4e11 joint states
    assert not counter.dense
    counts = counter.add(torch.tensor([[[1, 2, 3, 4], [1, 2, 3, 4], [5, 6, 7, 8]]]))
    assert counts.tolist() == [[1, 2, 1]]
    assert counter.keys[0].numel() == 2 and counter.sparse_counts[0].numel() == 2
    assert counter.counts.numel() == 0


def test_policies_never_choose_a_masked_move():
    for name in ("central_q", "decentral_q"):
        cfg = load_config("paper_2uav", [f"agent={name}"])
        env = UavNomaEnv(cfg.scenario, batch_size=64, seed=1)
        agent = make_agent(cfg, env.sim, seed=2)
        for eps in (1.0, 0.0):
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
            assert chosen.all(), (name, eps)


@pytest.mark.parametrize("name", ["central_q", "decentral_q", "independent_q"])
def test_learner_value_never_beats_the_vi_optimum(name):
    cfg = load_config(
        "small_2uav",
        [
            f"agent={name}",
            "train.envs=64",
            "train.total_frames=64000",
            "train.eval_every=0",
            "train.progress=false",
        ],
    )
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        trainer = Trainer(cfg, d)
        trainer.run()
    solution = oracle_vi(trainer.env.sim, gamma=cfg.agent_config.gamma, n_draws=256)
    score = solution.compare_to_optimal(trainer.agent.joint_q())
    assert score["mean_value_loss"] >= -1e-9
    assert score["mean_policy_value"] <= score["mean_optimal_value"] + 1e-9


def test_central_q_reaches_the_vi_optimal_policy_on_a_small_scenario(tmp_path):
    # Deterministic users (p = 1) make the optimum exact; near-ties (symmetric moves) are
    # allowed a tolerance far below the value scale (~418).
    cfg = load_config(
        "small_2uav_det",
        [
            "train.envs=256",
            "train.total_frames=2500000",
            "train.eval_every=0",
            "train.progress=false",
            "agents.central_q.alpha=0.5",
            "agents.central_q.epsilon.decay_frames=2000000",
        ],
    )
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    solution = oracle_vi(trainer.env.sim, gamma=cfg.agent_config.gamma, n_draws=16)
    score = solution.compare_to_optimal(trainer.agent.joint_q(), tol=0.05)
    assert score["optimal_action_share"] >= 0.99, score
    assert score["mean_value_loss"] < 1e-3, score
    learned = run_test(trainer.agent.greedy_policy(), cfg.scenario, cfg.eval)
    best = solution.trajectory(n_slots=cfg.eval.slots)
    assert learned.steady_state == pytest.approx(best.expected_reward[-20:].mean().item(), abs=1e-3)


@given(
    st.lists(st.integers(0, 4), min_size=1, max_size=40),
    st.floats(0.05, 1.0),
    st.floats(0.5, 1.0),
    st.integers(0, 1000),
)
def test_visit_step_sizes_follow_the_sequential_schedule(index, alpha, power, seed):
    from deepnoma.agents.tabular_ops import visit_step_sizes

    g = torch.Generator().manual_seed(seed)
    table = torch.randn(5, generator=g, dtype=torch.float64)
    visits = torch.randint(0, 3, (5,), generator=g)
    target = torch.randn(len(index), generator=g, dtype=torch.float64)
    expected, n = table.clone(), visits.clone()
    for i, t in zip(index, target.tolist(), strict=True):
        n[i] += 1
        step = max(0.01, alpha * n[i].item() ** -power)
        expected[i] += step * (t - expected[i])
    steps = visit_step_sizes(visits, torch.tensor(index), alpha, power, 0.01)
    apply_sequentially(table, torch.tensor(index), target, steps)
    assert torch.allclose(table, expected, rtol=1e-9, atol=1e-9)
    assert torch.equal(visits, n)


def test_sequential_mode_is_the_papers_algorithm_step_for_step(tmp_path):
    cfg = load_config(
        "small_2uav",
        [
            "agents.central_q.mode=sequential",
            "train.envs=1",
            "train.total_frames=600",
            "train.eval_every=0",
            "train.progress=false",
            "agents.central_q.dtype=float64",
            "agents.central_q.epsilon.decay_frames=500",
        ],
    )
    trainer = Trainer(cfg, tmp_path)
    assert trainer.frames_per_batch == cfg.train.steps_per_batch  # one copy, T slots a batch
    trainer.run()
    # The same algorithm written as a plain loop over single env steps, on an env and an
    # exploration stream seeded like the trainer's.

    from deepnoma.schedules import epsilon_at

    env_seed, agent_seed = run_seeds(cfg.seed)
    # A sequential run's env draws its copy's own counter-based stream (env_seeding=auto).
    env = UavNomaEnv(cfg.scenario, batch_size=1, seed=env_seed, seeding="per_copy")
    agent = CentralQ(cfg.agent_config, env.sim, agent_seed)
    q = agent.q[0].clone()  # the loop below is the only writer of this table
    a_cfg = cfg.agent_config
    td = env.reset()
    for frame in range(600):
        agent.policy.epsilon = epsilon_at(a_cfg.epsilon, frame)
        td = agent.policy(td)
        out, td = env.step_and_maybe_reset(td)
        s = out["joint_index"].item()
        a = joint_actions(out["agents", "action"], 4).item()
        nxt = out["next"]
        allowed = joint_action_mask(nxt["agents", "action_mask"])[0]
        best = q[nxt["joint_index"].item()][allowed].max().item()
        target = nxt["reward"].item() + a_cfg.gamma * best
        q[s, a] += a_cfg.alpha * (target - q[s, a])
        agent.q[0].copy_(q)  # what the policy reads: this loop's table
        agent.load_state_dict(agent.state_dict())
    assert torch.allclose(trainer.agent.q[0], q, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("preset", "overrides"), [("paper_2uav", []), ("small_2uav", ["scenario.hover=true"])]
)
def test_joint_masks_by_state_are_the_env_masks(preset, overrides):
    # CentralQ gathers its masks by joint state instead of combining the observed per-UAV
    # masks: the two must agree at every joint state the env can be in.
    sc = load_config(preset, overrides).scenario
    g = sc.grid.n_cells
    sim = NomaSimulator(sc, batch_size=g**2, seed=0)
    every = torch.arange(g**2)
    sim.index = torch.stack((every // g, every % g), dim=-1)
    by_state = joint_state_mask(sim.allowed, 2)
    assert torch.equal(by_state[sim.joint_index()], joint_action_mask(sim.action_mask()))


@given(st.integers(1, 4), st.integers(2, 6), st.integers(0, 10**6))
def test_split_joint_table_equals_the_division(n, a, seed):
    joint = torch.randint(a**n, (7, 3), generator=torch.Generator().manual_seed(seed))
    radix = a ** torch.arange(n - 1, -1, -1)
    assert torch.equal(split_joint_actions(joint, n, a), (joint.unsqueeze(-1) // radix) % a)


def _direct_greedy(agent, td, member):
    """A tabular learner's greedy actions computed row by row from the observed masks."""
    cells, mask = td["agents", "info", "cell_index"], td["agents", "action_mask"]
    n, a = agent.n_uavs, agent.n_actions
    if agent.name == "central_q":
        return joint_greedy(agent.q[member], td, n, a)
    if agent.name == "linear_sarsa":
        q = agent.q_values(cells, member)
        return split_joint_actions(masked_argmax(q, joint_action_mask(mask)), n, a)
    return masked_argmax(agent.q[member, torch.arange(n), cells], mask)


def _values(agent):
    return agent.w if agent.name == "linear_sarsa" else agent.q


def _every_state(cfg):
    """A simulator of one copy per joint state of ``cfg``, and a tensordict of those states."""
    g = cfg.scenario.grid.n_cells
    sim = NomaSimulator(cfg.scenario, batch_size=g**2, seed=0)
    every = torch.arange(g**2)
    sim.index = torch.stack((every // g, every % g), dim=-1)  # every joint state once
    td = TensorDict(
        {
            "joint_index": sim.joint_index(),
            "agents": {"action_mask": sim.action_mask(), "info": {"cell_index": sim.index}},
        },
        batch_size=[g**2],
    )
    return sim, td


@pytest.mark.parametrize("name", ["central_q", "decentral_q", "linear_sarsa"])
def test_the_greedy_choice_follows_every_change_of_the_values(name):
    # The policies gather every state's greedy action from tables kept in step with the
    # values: after an update and after a restore they must give what the row-by-row masked
    # argmax gives (ties to the lowest action), for every member of a stack.
    cfg = load_config("small_2uav", [f"agent={name}", "scenario.hover=true"])
    sim, td = _every_state(cfg)
    agent, other = make_agent(cfg, sim, [0, 1]), make_agent(cfg, sim, [2, 3])
    gen = torch.Generator().manual_seed(0)
    # Few distinct values, so that ties are everywhere (set by hand, then restored, which
    # is what tells a learner its values changed).
    for learner in (agent, other):
        _values(learner).copy_(torch.randint(0, 3, _values(learner).shape, generator=gen))
        for k in range(2):
            learner.load_state_dict(learner.state_dict(k), k)
    env = UavNomaEnv(cfg.scenario, batch_size=2 * 8, seed=0, keys="full")
    collector = probed_collector(env, agent.policy, 2 * 8 * 5, agent.generators())
    batches = iter(collector)
    changes = [
        lambda: agent.update(next(batches)),  # an update
        lambda: agent.load_state_dict(other.state_dict(1), 0),  # a restore of one member
    ]
    for change in [lambda: None, *changes, *changes]:
        change()
        for k in range(2):
            chosen = agent.greedy_policy(k)(td.clone())["agents", "action"]
            assert torch.equal(chosen, _direct_greedy(agent, td, k))
    collector.shutdown()


@pytest.mark.parametrize("name", ["central_q", "decentral_q"])
def test_the_bootstrap_max_by_state_is_the_masked_max_of_the_next_rows(name):
    # The updates gather each next state's max from the row tables: the same values as the
    # masked max over the gathered rows and observed masks.
    cfg = load_config("small_2uav", [f"agent={name}", "scenario.hover=true"])
    sim, _ = _every_state(cfg)
    agent = make_agent(cfg, sim, 0)
    agent.q.copy_(torch.randn(agent.q.shape, generator=torch.Generator().manual_seed(0)))
    agent.load_state_dict(agent.state_dict())
    mask = sim.action_mask()  # [G^2, 2, A]
    if name == "central_q":
        s2 = sim.joint_index()
        expected = (agent.q[0, s2].masked_fill(~joint_action_mask(mask), float("-inf"))).amax(-1)
        assert torch.equal(agent.rows.max.index_select(0, s2), expected)
    else:
        s2 = sim.index
        rows = agent.q[0, torch.arange(2), s2]  # [G^2, 2, A]
        expected = rows.masked_fill(~mask, float("-inf")).amax(-1)
        flat = (s2 + torch.tensor([0, sim.n_cells])).reshape(-1)
        assert torch.equal(agent.rows.max.index_select(0, flat).view(s2.shape), expected)


SPARSE = "sparse joint counts"


@pytest.mark.parametrize(
    ("name", "extra", "b", "t"),
    [
        ("central_q", (), 7, 5),
        ("decentral_q", (), 7, 5),
        ("decentral_q", (), 3, 2),  # fewer next cells than (UAV, cell) pairs
        ("decentral_q", (SPARSE,), 7, 5),  # each member's own sparse joint counts
        ("independent_q", (), 7, 5),
        ("linear_sarsa", (), 7, 5),
        ("linear_sarsa", ("agents.linear_sarsa.variant=discounted",), 7, 5),
        ("linear_sarsa", ("agents.linear_sarsa.batch_step=sum",), 7, 5),
    ],
)
def test_the_members_of_a_stack_act_and_learn_as_each_seed_alone(name, extra, b, t, monkeypatch):
    # One learner of K members: tables with a leading member axis, one policy call over
    # K x B rows and one update. Each member must draw, choose and learn exactly what the
    # one-member learner of its seed does alone, also after a restore of one member.
    k = 3
    sparse = SPARSE in extra
    if sparse:  # the counts of more than 2^24 joint states (n4_uav), on a small grid
        monkeypatch.setattr(decentral_q, "_DENSE_LIMIT", 0)
        extra = tuple(e for e in extra if e != SPARSE)
    cfg = load_config("small_2uav", [f"agent={name}", "scenario.hover=true", *extra])
    env = UavNomaEnv(cfg.scenario, batch_size=k * b, seed=0, keys="full")
    stack = make_agent(cfg, env.sim, list(range(k)))
    twins = [make_agent(cfg, env.sim, seed) for seed in range(k)]
    if name == "decentral_q":
        assert stack.visits.dense == (not sparse)
    for m in [stack, *twins]:
        m.set_progress(int(0.4 * cfg.agent_config.epsilon.decay_frames))  # both branches
    collector = probed_collector(env, stack.policy, k * b * t, stack.generators())
    for i, batch in zip(range(6), collector, strict=False):
        for j, twin in enumerate(twins):  # member j's rows: its twin's choices, slot by slot
            rows = batch[j * b : (j + 1) * b]
            for slot in range(t):
                seen = rows[:, slot].exclude(("agents", "action"), "next")
                chosen = twin.policy(seen)["agents", "action"]
                assert torch.equal(chosen, rows[:, slot]["agents", "action"]), (i, j, slot)
        metrics = stack.update(batch)
        for j, twin in enumerate(twins):
            assert metrics[j] == twin.update(batch[j * b : (j + 1) * b])[0], (i, j)
            _assert_same_state(stack.state_dict(j), twin.state_dict())
        if i == 1:  # a restore of member 0 from another state
            if name == "linear_sarsa":  # its pending transitions belong to its own copies
                state = twins[0].state_dict()
                state["w"] += 0.5
            else:
                state = twins[1].state_dict()
            stack.load_state_dict(state, 0)
            twins[0].load_state_dict(state)
    collector.shutdown()


def _assert_same_state(a, b, path=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            _assert_same_state(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    else:
        assert a == b, path


@given(st.integers(1, 12), st.integers(1, 6), st.integers(0, 10**6))
def test_one_masked_max_gives_the_masked_max_and_argmax(rows, cols, seed):
    # Few distinct values, so rows tie; some rows have every entry ruled out.
    g = torch.Generator().manual_seed(seed)
    values = torch.randint(-2, 3, (rows, cols), generator=g).double() / 4
    mask = torch.rand(rows, cols, generator=g) < 0.6
    mask[torch.rand(rows, generator=g) < 0.2] = False
    best, where = masked_max_argmax(values, ~mask)
    assert torch.equal(best, masked_max(values, mask))
    assert torch.equal(where, masked_argmax(values, mask))


@given(st.integers(1, 30), st.integers(1, 6), st.integers(0, 10**6))
def test_patched_row_tables_are_a_full_remake(rows, cols, seed):
    g = torch.Generator().manual_seed(seed)
    values = torch.randint(-2, 3, (rows, cols), generator=g).double() / 4
    allowed = torch.rand(rows, cols, generator=g) < 0.7
    tables = RowMaxTables(~allowed)
    tables.rebuild(values)
    for _ in range(3):
        written = torch.unique(torch.randint(rows, (rows // 2 + 1,), generator=g))
        values[written] += torch.randint(-1, 2, (written.numel(), cols), generator=g).double()
        tables.patch(values, written)
        assert torch.equal(tables.max, masked_max(values, allowed))
        assert torch.equal(tables.argmax, masked_argmax(values, allowed))


@pytest.mark.parametrize("k", [1, 3])  # one learner, and the members of a stack
def test_row_tables_patched_after_an_update_are_a_full_remake(k):
    # After an update the greedy and max tables are patched for the states it wrote only:
    # the result must be every row made anew, bit for bit.
    cfg = load_config("small_2uav", ["agent=central_q", "scenario.hover=true"])
    b, t = 64, 8  # 512 transitions per seed: more than the 324 joint states
    env = UavNomaEnv(cfg.scenario, batch_size=k * b, seed=0, keys="full")
    learner = make_agent(cfg, env.sim, list(range(k)))
    learner.set_progress(int(0.4 * cfg.agent_config.epsilon.decay_frames))
    collector = probed_collector(env, learner.policy, k * b * t, learner.generators())
    allowed = joint_state_mask(env.sim.allowed, 2).repeat(k, 1)  # [K * G^2, A^2]
    for _, batch in zip(range(5), collector, strict=False):
        learner.update(batch)
        q = learner.q.reshape(allowed.shape)
        assert torch.equal(learner.rows.argmax, masked_argmax(q, allowed))
        assert torch.equal(learner.rows.max, masked_max(q, allowed))
    collector.shutdown()
