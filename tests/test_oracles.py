"""Tests of the non-learning methods: eq. (14) baseline, static oracle and value iteration."""

from __future__ import annotations

import math

import pytest
import torch

from deepnoma import grid as G
from deepnoma import physics
from deepnoma.agents import make_agent
from deepnoma.agents.central_q import joint_table_policy
from deepnoma.config import load_config
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles import (
    as_simulator,
    cluster_owner,
    compare_policy_to_optimal,
    default_draws,
    distinct_placements,
    expected_sum_rate,
    joint_states,
    joint_transitions,
    n_placements,
    optimization_expected_sum_rate,
    optimization_placement,
    optimization_sum_rate,
    oracle_static,
    oracle_vi,
    sum_rate_moments,
)
from deepnoma.test_scenario import policy_joint_actions, run_test

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def paper():
    return load_config("paper_2uav").scenario


@pytest.fixture(scope="module")
def small():
    return load_config("small_2uav").scenario


@pytest.fixture(scope="module")
def tiny():
    return load_config("tiny_1uav").scenario


@pytest.fixture(scope="module")
def small_vi(small):
    return oracle_vi(small, gamma=0.9, draws=default_draws(small, 128, seed=3))


def _rate(params: physics.ChannelParams, d2_cells: int) -> float:
    """Closed form of one always-present user at squared cell distance d2: log2(1 + snr h)."""
    d2 = params.cell_size_m**2 * d2_cells + params.altitude_m**2
    return math.log2(1.0 + params.snr_scale * d2 ** (-params.path_loss_exponent / 2))


# ----------------------------------------------------------------------------- optimization


def test_optimization_picks_the_paper_cells(paper):
    opt = optimization_placement(paper)
    assert opt.cells.tolist() == [[5, 5], [15, 5]]
    assert opt.state_numbers.tolist() == [45, 145]
    # The chosen cell maximizes eq. (14) over the whole grid, cluster by cluster.
    assert torch.allclose(opt.objective, opt.objective_map.flatten(1).amax(1), rtol=0, atol=0)


def test_optimization_ties_go_to_the_lowest_state_number():
    # One 2x1 cluster: cells (2, 2) and (3, 2) tie; eq. (14) must take (2, 2).
    sc = load_config(
        "tiny_1uav",
        overrides=["scenario.users.clusters=[{x: [2, 3], y: [2, 2], p: 0.5}]"],
    ).scenario
    opt = optimization_placement(sc)
    assert opt.cells.tolist() == [[2, 2]]


def test_optimization_needs_one_cluster_per_uav():
    sc = load_config("n4_uav", overrides=["scenario.n_uavs=3", "scenario.test_start=null"]).scenario
    with pytest.raises(ValueError, match="4 clusters for n_uavs=3"):
        optimization_placement(sc)
    pm = load_config(
        "tiny_1uav",
        overrides=["scenario.users.clusters=[]", f"scenario.users.prob_map={[[0.5] * 5] * 5}"],
    ).scenario
    with pytest.raises(ValueError, match=r"needs users\.clusters"):
        optimization_placement(pm)


def test_fixed_sets_against_closed_form(small):
    # Both users always present; UAV 0 (cluster 0 at (1, 2)) parked at (6, 2) and UAV 1 (cluster 1
    # at (5, 2)) at (2, 2): fixed sets make each UAV serve the far user, eq. 9 the near one.
    sc = load_config(
        "small_2uav",
        overrides=["scenario.users.clusters.0.p=1.0", "scenario.users.clusters.1.p=1.0"],
    ).scenario
    sim = as_simulator(sc)
    assert cluster_owner(sim).tolist() == [0, 1]
    index = G.index_of_cell(torch.tensor([[6, 2], [2, 2]]), sim.ny)
    draws = torch.ones(5, 3, 2, dtype=torch.bool)
    fixed = optimization_sum_rate(sim, draws, placement=index)
    assert fixed.shape == (5, 3)
    p = sc.channel
    assert torch.allclose(
        fixed, torch.full((5, 3), _rate(p, 25) + _rate(p, 9), dtype=torch.float64)
    )
    dynamic = expected_sum_rate(sim, index, draws[:, 0])
    assert float(dynamic) == pytest.approx(2 * _rate(p, 1), rel=1e-12)
    mean, se = optimization_expected_sum_rate(sim, draws[:, 0], placement=index)
    assert mean == pytest.approx(_rate(p, 25) + _rate(p, 9), rel=1e-12) and se == 0.0


def test_optimization_on_paper_equals_dynamic_association(paper):
    # At (5, 5) and (15, 5) every user is nearer its own cluster's UAV: fixed sets == eq. 9.
    draws = default_draws(paper, 64, seed=1)
    opt = optimization_placement(paper)
    per_slot = optimization_sum_rate(paper, draws)
    assert per_slot.shape == (64,)
    dyn = physics.rewards(
        opt.cells,
        torch.from_numpy(_full_maps(paper, draws)),
        paper.channel,
        torch.float64,
    ).central
    assert torch.allclose(per_slot, dyn, rtol=1e-12, atol=0)
    mean, se = optimization_expected_sum_rate(paper, draws)
    assert mean == pytest.approx(float(per_slot.mean()), rel=1e-12)
    assert se == pytest.approx(float(per_slot.std() / 8), rel=1e-9)


def _full_maps(scenario, draws):
    """[M, C] candidate-cell draws as [M, Nx, Ny] presence maps (for ``physics.rewards``)."""
    sim = NomaSimulator(scenario, 1)
    maps = torch.zeros(draws.shape[0], sim.n_cells, dtype=torch.bool)
    maps[:, sim.user_index] = draws
    return maps.view(-1, sim.nx, sim.ny).numpy()


# ----------------------------------------------------------------------------- expected rate


def test_expected_reward_closed_form_one_uav(tiny):
    sim = as_simulator(tiny)
    index = torch.arange(sim.n_cells).unsqueeze(-1)
    mean, se = sum_rate_moments(sim, index, n_draws=16)
    want = torch.tensor(
        [_rate(tiny.channel, (x - 2) ** 2 + (y - 4) ** 2) for x, y in sim.cells.tolist()],
        dtype=torch.float64,
    )
    assert torch.allclose(mean, want, rtol=1e-13, atol=0)
    assert (se == 0).all()


def test_moments_match_a_naive_loop_and_chunking(small):
    draws = default_draws(small, 50, seed=7)
    index = torch.tensor([[1, 13], [0, 17], [13, 1], [4, 4], [9, 2]])
    mean, se = sum_rate_moments(small, index, draws)
    maps = torch.from_numpy(_full_maps(small, draws))
    cells = G.cell_from_index(index, small.grid.ny)
    per_draw = physics.rewards(cells.unsqueeze(1), maps, small.channel, torch.float64).central
    assert torch.allclose(mean, per_draw.mean(1), rtol=1e-12, atol=1e-12)
    assert torch.allclose(se, per_draw.std(1) / math.sqrt(50), rtol=1e-9, atol=1e-12)
    assert mean[3] == small.channel.collision_penalty and se[3] == 0  # a shared cell
    tiny_chunks = sum_rate_moments(small, index, draws, chunk_elements=7)
    assert torch.allclose(tiny_chunks[0], mean, rtol=1e-13, atol=0)
    assert expected_sum_rate(small, index[0], draws).shape == ()


def test_input_validation(small):
    with pytest.raises(ValueError, match="index must be"):
        expected_sum_rate(small, torch.tensor([1, 2, 3]), n_draws=4)
    with pytest.raises(ValueError, match="flat cells must lie"):
        expected_sum_rate(small, torch.tensor([1, 18]), n_draws=4)
    with pytest.raises(ValueError, match="user draws must be"):
        expected_sum_rate(small, torch.tensor([1, 2]), torch.ones(4, 5, dtype=torch.bool))


# ----------------------------------------------------------------------------- static oracle


def test_distinct_placements():
    p = distinct_placements(5, 3, block=7)
    assert p.shape == (n_placements(5, 3), 3) == (60, 3)
    assert not physics.shared_cells(p).any()
    radix = torch.tensor([25, 5, 1])
    assert ((p * radix).sum(-1).diff() > 0).all()


def test_static_oracle_equals_brute_force(small):
    draws = default_draws(small, 256, seed=0)
    res = oracle_static(small, draws)
    assert res.exact and res.method == "exhaustive" and res.label == "optimal"
    assert res.n_evaluated == 18 * 17
    maps = torch.from_numpy(_full_maps(small, draws))
    best, best_val = None, -math.inf
    for a in range(18):
        for b in range(18):
            if a == b:
                continue
            cells = G.cell_from_index(torch.tensor([a, b]), small.grid.ny)
            val = float(physics.rewards(cells, maps, small.channel, torch.float64).central.mean())
            if val > best_val + 1e-12:
                best, best_val = (a, b), val
    assert tuple(res.index.tolist()) == best
    assert res.expected_sum_rate == pytest.approx(best_val, rel=1e-12)
    assert res.cells.tolist() == [[1, 2], [5, 2]] and res.state_numbers.tolist() == [2, 14]
    assert res.std_error > 0


def test_static_oracle_local_search(small):
    draws = default_draws(small, 128, seed=0)
    exact = oracle_static(small, draws)
    for hood in ("any", "adjacent"):
        res = oracle_static(small, draws, max_exhaustive=0, n_restarts=3, neighbourhood=hood)
        assert not res.exact and res.method == "local_search" and res.label == "best known"
        assert res.expected_sum_rate <= exact.expected_sum_rate + 1e-12
    assert res.expected_sum_rate == pytest.approx(exact.expected_sum_rate)  # starts at eq. 14
    with pytest.raises(ValueError, match="neighbourhood"):
        oracle_static(small, draws, neighbourhood="far")


def test_static_oracle_n4_local_search_beats_its_start():
    sc = load_config("n4_uav").scenario
    draws = default_draws(sc, 16, seed=0)
    res = oracle_static(sc, draws, n_restarts=1, search_draws=8)
    assert res.method == "local_search" and not res.exact and res.cells.shape == (4, 2)
    start = expected_sum_rate(sc, optimization_placement(sc).index, draws)
    assert res.expected_sum_rate >= float(start) - 1e-9


# ----------------------------------------------------------------------------- value iteration


def test_joint_transitions_match_the_simulator(small):
    sim = NomaSimulator(small, batch_size=64, seed=5)
    next_state, allowed = joint_transitions(sim)
    assert next_state.shape == allowed.shape == (18**2, 16)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        s = sim.joint_index()
        act = torch.randint(4, (64, 2), generator=gen)
        ja = act[:, 0] * 4 + act[:, 1]
        mask = sim.action_mask()
        out = sim.step(act)
        assert torch.equal(sim.joint_index(), next_state[s, ja])
        assert torch.equal(allowed[s, ja], mask.gather(-1, act.unsqueeze(-1)).squeeze(-1).all(-1))
        assert torch.equal(allowed[s, ja], ~out.invalid.any(-1))
    assert torch.equal(joint_states(sim)[sim.joint_index()], sim.index)


def test_vi_reward_table_and_bellman(small_vi, small):
    sol = small_vi
    sim = as_simulator(small)
    cells = joint_states(sim)
    collide = cells[:, 0] == cells[:, 1]
    assert (sol.reward[collide] == small.channel.collision_penalty).all()
    assert (sol.reward_std_error[collide] == 0).all()
    assert torch.isinf(sol.q[~sol.allowed]).all() and torch.isfinite(sol.q[sol.allowed]).all()
    backup = sol.reward[sol.next_state] + sol.gamma * sol.v[sol.next_state]
    assert torch.allclose(sol.q[sol.allowed], backup[sol.allowed], rtol=0, atol=1e-7)
    assert torch.allclose(sol.v, sol.q.amax(-1), rtol=0, atol=0)
    # The best static placement is the best state of the reward table (same draws).
    res = oracle_static(small, default_draws(small, 128, seed=3))
    best = int(torch.where(collide, -math.inf, sol.reward).argmax())
    assert cells[best].tolist() == res.index.tolist()


def test_vi_dominates_other_policies(small_vi):
    sol = small_vi
    gen = torch.Generator().manual_seed(0)
    policies = []
    for _ in range(5):  # random deterministic policies over the allowed joint actions
        scores = torch.rand(sol.allowed.shape, generator=gen).masked_fill(~sol.allowed, -1.0)
        policies.append(scores.argmax(-1))
    myopic = torch.where(sol.allowed, sol.reward[sol.next_state], -math.inf).argmax(-1)
    policies.append(myopic)
    for pi in policies:
        v_pi = sol.policy_value(pi)
        assert (sol.v >= v_pi - 1e-7).all()
    assert (sol.v - sol.policy_value(policies[0])).max() > 1.0
    with pytest.raises(ValueError, match="masked joint action"):
        sol.policy_value(torch.zeros(sol.v.shape[0], dtype=torch.long))
    stay = sol.policy_value(torch.zeros(sol.v.shape[0], dtype=torch.long), allow_masked=True)
    assert stay.shape == sol.v.shape


def test_compare_to_optimal(small_vi):
    sol = small_vi
    out = sol.compare_to_optimal(sol.q)
    assert out["mean_value_loss"] == pytest.approx(0.0, abs=1e-6)
    assert out["max_value_loss"] == pytest.approx(0.0, abs=1e-6)
    assert out["optimal_action_share"] == 1.0 and out["n_states"] == 18**2
    # Masked entries are ignored whatever their value.
    assert (
        sol.compare_to_optimal(sol.q.masked_fill(~sol.allowed, 1e9))["optimal_action_share"] == 1.0
    )
    gen = torch.Generator().manual_seed(1)
    noisy = sol.q + 5.0 * torch.randn(sol.q.shape, generator=gen, dtype=torch.float64)
    bad = sol.compare_to_optimal(noisy)
    assert bad["mean_value_loss"] > 0 and bad["optimal_action_share"] < 1.0
    s0 = int(sol.joint_state(torch.tensor([[6, 1], [6, 3]])))
    w = torch.zeros(sol.v.shape[0]).index_fill_(0, torch.tensor([s0]), 1.0)
    one = sol.compare_to_optimal(noisy, state_weights=w)
    v_pi = sol.policy_value(torch.where(sol.allowed, noisy, -math.inf).argmax(-1))
    assert one["n_states"] == 1
    assert one["mean_value_loss"] == pytest.approx(float(sol.v[s0] - v_pi[s0]), abs=1e-6)
    with pytest.raises(ValueError, match="q_table must be"):
        sol.compare_to_optimal(sol.q[:, :4])


def test_any_policy_is_scored_on_every_joint_state(small_vi, small):
    sol = small_vi
    # The optimal policy, run as a policy module, loses nothing.
    optimal = policy_joint_actions(joint_table_policy(sol.q, 2, sol.n_actions), small)
    out = compare_policy_to_optimal(sol, optimal)
    assert out["mean_value_loss"] == pytest.approx(0.0, abs=1e-6)
    assert out["optimal_action_share"] == 1.0
    # A network learner's greedy actions, numbered as oracle_vi numbers them: following them
    # from the test start must reproduce the path the env takes under the same policy.
    cfg = load_config(
        "small_2uav", ["agent=vdn", "eval.draws=2", "eval.slots=12", "eval.steady_slots=4"]
    )
    sim = NomaSimulator(small, batch_size=1)
    torch.manual_seed(0)
    policy = make_agent(cfg, sim, seed=0).greedy_policy()
    pi = policy_joint_actions(policy, small)
    path = sol.joint_state(torch.as_tensor(run_test(policy, small, cfg.eval).cells))
    assert torch.equal(sol.next_state[path[:-1], pi[path[:-1]]], path[1:])
    scored = compare_policy_to_optimal(sol, pi)
    assert scored["mean_value_loss"] > 0 and scored["optimal_action_share"] < 1.0
    with pytest.raises(ValueError, match="masked joint action"):
        compare_policy_to_optimal(sol, torch.zeros_like(pi))  # "left" from the left edge


def test_vi_trajectory_shortest_path(tiny):
    sol = oracle_vi(tiny, gamma=0.9, n_draws=4)
    traj = sol.trajectory()  # from test_start (5, 1), episode_length slots
    assert traj.cells.shape == (tiny.episode_length + 1, 1, 2)
    assert traj.cells[0].tolist() == [[5, 1]]
    dist = (traj.cells[:, 0] - torch.tensor([2, 4])).abs().sum(-1)
    assert dist[:7].tolist() == [6, 5, 4, 3, 2, 1, 0]  # arrives by a shortest path
    assert (dist[7:] <= 1).all()  # then oscillates next to the user (no hover)
    assert torch.allclose(traj.expected_reward, sol.reward[traj.joint_states[1:]])
    assert traj.state_numbers[6].tolist() == [9]


def test_vi_rejects_bad_arguments(small):
    with pytest.raises(ValueError, match="gamma"):
        oracle_vi(small, gamma=1.0, n_draws=2)
    with pytest.raises(ValueError, match="value iteration is for small N"):
        oracle_vi(load_config("n4_uav").scenario, n_draws=2)


@pytest.mark.slow
def test_paper_oracles_agree_with_the_paper(paper):
    draws = default_draws(paper, 1024, seed=0)
    res = oracle_static(paper, draws)
    assert res.cells.tolist() == [[5, 5], [15, 5]]
    sol = oracle_vi(paper, gamma=0.9, draws=draws)
    traj = sol.trajectory()
    assert traj.cells[0].tolist() == [[20, 5], [20, 6]]
    # UAV 1 ends on the left cluster, UAV 2 on the right one, each at or next to its centre.
    for t in range(20, 41):
        assert (traj.cells[t, 0] - torch.tensor([5, 5])).abs().sum() <= 1
        assert (traj.cells[t, 1] - torch.tensor([15, 5])).abs().sum() <= 1


@pytest.mark.parametrize("fixed", [False, True])
def test_oracle_rewards_make_the_association_once_per_placement(fixed):
    # central_rewards runs physics.evaluate in its two halves, the association once per
    # placement and broadcast over the draws: the same bits as evaluating the keys expanded
    # over every draw (its old schedule), with the real (eq. 9) and fixed (eqs. 15-16) sets.
    from deepnoma.oracles.sum_rate import central_rewards

    sim = NomaSimulator(load_config("paper_2uav").scenario, batch_size=1)
    g = torch.Generator().manual_seed(3)
    index = torch.randint(0, sim.n_cells, (37, 2), generator=g)
    index[:3, 1] = index[:3, 0]  # shared cells: the collision penalty
    draws = torch.rand(50, sim.user_cells.shape[0], generator=g) < 0.4
    c = sim.user_cells.shape[0]
    owner = torch.randint(0, 2, (c,), generator=g) if fixed else None
    if fixed:
        d2 = physics.squared_cell_distance(sim.cells[index], sim.user_cells)
        keys = physics.fixed_association_keys(d2, owner)
    else:
        keys = sim.keys_at(index)
    p, m = index.shape[0], draws.shape[0]
    expanded = keys.transpose(0, 1).unsqueeze(2).expand(2, p, m, c).permute(1, 2, 0, 3)
    lut = physics.gain_lut(19**2 + 9**2, sim.params, torch.float64)
    old = physics.evaluate(expanded, draws, index.unsqueeze(1), lut, sim.params)
    assert torch.equal(central_rewards(sim, index, draws, owner), old.central)
