"""Exact policy evaluation: the Markov-chain quantities by hand, and the NOMA joint MDP."""

from fractions import Fraction as Fr

import pytest
import torch

from deepnoma import physics
from deepnoma.approx.features import StateAggregation, TileCoding, feature_matrix
from deepnoma.config import load_config
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles.markov_chain import (
    discounted_values,
    discounted_visits,
    episodic_distribution,
    expected_visits,
    recurrent_classes,
    stationary_distribution,
)
from deepnoma.oracles.policy_evaluation import (
    check_policy,
    epsilon_greedy_policy,
    evaluate_policy,
    greedy_policy,
    joint_mdp,
    on_policy_distribution,
    optimal_policy,
    policy_chain,
    prediction_problem,
    start_distribution,
    uniform_policy,
)
from deepnoma.oracles.value_iteration import oracle_vi, policy_value


def f64(rows):
    return torch.tensor(rows, dtype=torch.float64)


# ---------------------------------------------------------------------- chains by hand
def test_episodic_visits_of_a_small_random_walk():
    # States 0, 1, 2; from 1 a fair step left or right; stepping off either end terminates.
    p = f64([[0, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0]])
    start = f64([0, 1, 0])
    # eta = h + eta P: eta_0 = eta_2 = eta_1 / 2, eta_1 = 1 + (eta_0 + eta_2) / 2 = 1 + eta_1 / 2.
    torch.testing.assert_close(expected_visits(p, start), f64([1, 2, 1]), rtol=0, atol=1e-12)
    torch.testing.assert_close(
        episodic_distribution(p, start), f64([0.25, 0.5, 0.25]), rtol=0, atol=1e-12
    )
    # Three steps from state 1: (0, 1, 0), (1/2, 0, 1/2), (0, 1/2, 0).
    torch.testing.assert_close(expected_visits(p, start, 3), f64([0.5, 1.5, 0.5]), rtol=0, atol=0)
    torch.testing.assert_close(
        episodic_distribution(p, start, 3), f64([0.2, 0.6, 0.2]), rtol=0, atol=1e-15
    )
    # Values to termination, gamma = 1, reward 1 per step: the expected remaining steps.
    torch.testing.assert_close(
        discounted_values(p, torch.ones(3, dtype=torch.float64), 1.0),
        f64([3, 4, 3]),
        rtol=0,
        atol=1e-12,
    )
    # Discounted visits: eta = h + gamma eta P with gamma = 1/2 from state 1:
    # eta_0 = eta_2 = eta_1 / 4, eta_1 = 1 + (eta_0 + eta_2) / 4 = 1 + eta_1 / 8: eta_1 = 8/7.
    torch.testing.assert_close(
        discounted_visits(p, start, 0.5), f64([2 / 7, 8 / 7, 2 / 7]), rtol=0, atol=1e-12
    )


def periodic_two_class_chain():
    # 0 is transient: to 1 with 1/3, to 3 with 2/3. Class {1, 2}: 1 <-> 2 (period 2).
    # Class {3, 4, 5}: 3 -> 4 -> 5 -> 3 (period 3).
    p = torch.zeros(6, 6, dtype=torch.float64)
    p[0, 1], p[0, 3] = 1 / 3, 2 / 3
    p[1, 2] = p[2, 1] = 1.0
    p[3, 4] = p[4, 5] = p[5, 3] = 1.0
    return p


def test_cesaro_distribution_of_a_periodic_chain_with_two_classes():
    p = periodic_two_class_chain()
    classes = recurrent_classes(p)
    assert classes.n_classes == 2
    assert classes.labels.tolist() == [-1, 0, 0, 1, 1, 1]
    assert classes.periods.tolist() == [2, 3]
    # From state 0: class {1, 2} with 1/3, split evenly; class {3, 4, 5} with 2/3.
    mu = stationary_distribution(p, f64([1, 0, 0, 0, 0, 0]))
    torch.testing.assert_close(mu, f64([0, 1 / 6, 1 / 6, 2 / 9, 2 / 9, 2 / 9]), rtol=0, atol=1e-12)
    # From the uniform start: class {1, 2} gets 2/6 + (1/6)(1/3) = 7/18, the other 11/18.
    mu = stationary_distribution(p, torch.full((6,), 1 / 6, dtype=torch.float64))
    want = [Fr(0), Fr(7, 36), Fr(7, 36), Fr(11, 54), Fr(11, 54), Fr(11, 54)]
    torch.testing.assert_close(mu, f64([float(v) for v in want]), rtol=0, atol=1e-12)
    # It is the Cesaro average: the running mean of d_0 P^t approaches it (no limit exists).
    d, total = f64([1, 0, 0, 0, 0, 0]), torch.zeros(6, dtype=torch.float64)
    for _ in range(6000):
        total += d
        d = d @ p
    torch.testing.assert_close(
        total / 6000, stationary_distribution(p, f64([1, 0, 0, 0, 0, 0])), rtol=0, atol=1e-3
    )


def test_bad_chains_are_refused():
    with pytest.raises(ValueError, match="sums to"):
        stationary_distribution(f64([[0.5, 0.4], [0, 1]]), f64([1, 0]))
    with pytest.raises(ValueError, match="non-negative"):
        discounted_values(f64([[1.5, -0.5], [0, 1]]), f64([0, 0]), 0.5)
    with pytest.raises(ValueError, match="square"):
        discounted_values(torch.ones(2, 3, dtype=torch.float64) / 3, f64([0, 0]), 0.5)
    with pytest.raises(ValueError, match="gamma"):
        discounted_values(f64([[1, 0], [0, 1]]), f64([0, 0]), 1.5)
    with pytest.raises(RuntimeError, match="singular"):  # gamma = 1 and no termination
        discounted_values(f64([[0, 1], [1, 0]]), f64([1, 1]), 1.0)
    with pytest.raises(ValueError, match="probability vector"):
        stationary_distribution(f64([[0, 1], [1, 0]]), f64([0.5, 0.6]))


# ---------------------------------------------------------------------- the joint MDP
@pytest.fixture(scope="module")
def tiny2():
    sc = load_config("tiny_2uav").scenario
    sol = oracle_vi(sc, gamma=0.9, n_draws=4)
    return sc, sol, joint_mdp(sc, reward=sol.reward)


def test_optimal_policy_has_the_optimal_values(tiny2):
    _, sol, mdp = tiny2
    ev = evaluate_policy(mdp, optimal_policy(sol), 0.9)
    # A deterministic policy's values as oracle_vi's own iterative policy_value finds them.
    q_rand = torch.rand(
        sol.q.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    greedy = greedy_policy(mdp.allowed, q_rand)
    torch.testing.assert_close(
        evaluate_policy(mdp, greedy, 0.9).v,
        policy_value(sol, greedy.argmax(-1), tol=1e-10),
        rtol=0,
        atol=1e-9,
    )
    # oracle_vi's V* is within 1e-8 of the truth; so is v_pi of its greedy policy.
    torch.testing.assert_close(ev.v, sol.v, rtol=0, atol=1e-7)
    allowed = mdp.allowed
    torch.testing.assert_close(ev.q[allowed], sol.q[allowed], rtol=0, atol=1e-7)
    assert bool(torch.isneginf(ev.q[~allowed]).all())


def test_uniform_policy_values_and_distributions(tiny2):
    sc, _, mdp = tiny2
    pi = uniform_policy(mdp.allowed)
    ev = evaluate_policy(mdp, pi, 0.9)
    nxt, r = mdp.next_state, mdp.reward
    # The Bellman equation, through the transition tables (not the sparse matrix).
    bellman = (pi * (r[nxt] + 0.9 * ev.v[nxt])).sum(-1)
    torch.testing.assert_close(bellman, ev.v, rtol=0, atol=1e-9)
    assert float(ev.v.max()) < float(oracle_vi(sc, gamma=0.9, reward=r).v.max())

    def push(d):  # d P_pi through the tables
        return torch.zeros_like(d).index_add_(
            0, nxt.reshape(-1), (d.unsqueeze(-1) * pi).reshape(-1)
        )

    # Without hovering every UAV changes the parity of x + y each slot: two closed classes
    # (equal or different parities of the two UAVs), each of period 2.
    classes = recurrent_classes(ev.transition)
    assert classes.n_classes == 2 and classes.periods.tolist() == [2, 2]
    mu = on_policy_distribution(mdp, pi, "continuing")
    torch.testing.assert_close(push(mu), mu, rtol=0, atol=1e-12)
    assert float(mu.sum()) == pytest.approx(1.0, abs=1e-12)
    for c in range(2):  # no transient states: each class keeps the start's mass
        inside = classes.labels == c
        assert float(mu[inside].sum()) == pytest.approx(float(mdp.start[inside].sum()), abs=1e-12)
    # Episodic: the mean over the episode's slots of the distribution at each slot.
    d, total = mdp.start.clone(), torch.zeros_like(mdp.start)
    for _ in range(mdp.episode_length):
        total += d
        d = push(d)
    episodic = on_policy_distribution(mdp, pi, "episodic")
    torch.testing.assert_close(episodic, total / mdp.episode_length, rtol=0, atol=1e-14)


def test_start_distribution_is_the_simulators():
    sc = load_config("tiny_2uav").scenario
    start = start_distribution(sc)
    cells = NomaSimulator(sc, 1).joint_states()
    collide = physics.shared_cells(cells).any(-1)
    assert bool((start[collide] == 0).all())
    torch.testing.assert_close(
        start[~collide], torch.full((25 * 24,), 1 / 600, dtype=torch.float64), rtol=0, atol=1e-15
    )
    fixed = load_config("tiny_2uav", overrides=["scenario.start=[[1,1],[5,5]]"]).scenario
    s = start_distribution(fixed)
    assert float(s.sum()) == 1.0 and int(s.argmax()) == 0 * 25 + 24


def test_joint_mdp_moves_as_the_simulator_does(tiny2):
    sc, _, mdp = tiny2
    sim = NomaSimulator(sc, 512, dtype=torch.float64, seed=3)
    g = torch.Generator().manual_seed(5)
    n_a = mdp.n_actions
    for _ in range(25):
        state = sim.joint_index()
        mask = sim.action_mask()  # [B, N, A]
        acts = torch.multinomial(mask.reshape(-1, n_a).double(), 1, generator=g).view(512, 2)
        joint = acts[:, 0] * n_a + acts[:, 1]
        assert bool(mdp.allowed[state, joint].all())
        out = sim.step(acts)
        torch.testing.assert_close(sim.joint_index(), mdp.next_state[state, joint], rtol=0, atol=0)
        assert not bool(out.invalid.any())
    sim.reset()
    assert bool((mdp.start[sim.joint_index()] > 0).all())


def test_policy_constructors(tiny2):
    _, sol, mdp = tiny2
    allowed, q = mdp.allowed, sol.q
    greedy = greedy_policy(allowed, q)
    assert torch.equal(greedy.argmax(-1), sol.greedy_actions())
    eps = epsilon_greedy_policy(allowed, q, 0.2)
    uni = uniform_policy(allowed)
    torch.testing.assert_close(eps, 0.8 * greedy + 0.2 * uni, rtol=0, atol=0)
    torch.testing.assert_close(epsilon_greedy_policy(allowed, q, 0.0), greedy, rtol=0, atol=0)
    # Per UAV, by hand at joint state 0 (both UAVs at cell (1, 1): moves "up" and "right").
    per = epsilon_greedy_policy(allowed, q, 0.2, per_uav=True, n_uavs=2)
    s, a = 0, 4
    best = int(sol.greedy_actions()[s])
    own = allowed[s].view(a, a).any(1).tolist()  # UAV 1's allowed moves (UAV 2's too here)
    for i in range(a):
        for j in range(a):
            p1 = 0.8 * (i == best // a) + 0.2 * own[i] / sum(own)
            p2 = 0.8 * (j == best % a) + 0.2 * own[j] / sum(own)
            assert float(per[s, i * a + j]) == pytest.approx(p1 * p2, abs=1e-15)
    check_policy(allowed, per)
    # NaN and masked entries never win the greedy choice.
    bad = q.clone()
    bad[:, 0] = float("nan")
    assert bool((greedy_policy(allowed, bad)[:, 0] == 0).all())
    with pytest.raises(ValueError, match="masked joint action"):
        check_policy(allowed, torch.full(allowed.shape, 1.0 / allowed.shape[1]))
    with pytest.raises(ValueError, match="sums to"):
        check_policy(allowed, 0.5 * uni)
    with pytest.raises(ValueError, match="epsilon"):
        epsilon_greedy_policy(allowed, q, 1.5)
    transition, reward = policy_chain(mdp, uni)
    assert transition.shape == (625, 625) and reward.shape == (625,)


def test_prediction_problems_on_the_joint_mdp():
    sc = load_config("small_2uav").scenario  # users present with p = 0.9 and 0.6: noisy rewards
    mdp = joint_mdp(sc, n_draws=64)  # with the reward's variance over the user draws
    sol = oracle_vi(sc, gamma=0.9, reward=mdp.reward)
    target = optimal_policy(sol)
    behaviour = epsilon_greedy_policy(mdp.allowed, sol.q, 0.3)
    problem = prediction_problem(mdp, target, 0.9, behaviour=behaviour)
    torch.testing.assert_close(problem.v_pi, sol.v, rtol=0, atol=1e-7)
    torch.testing.assert_close(
        problem.mu, on_policy_distribution(mdp, behaviour, "episodic"), rtol=0, atol=0
    )
    table = feature_matrix(StateAggregation(6, 3, 2, 1, 1))
    # At the true values every Bellman-type error vanishes but the TD error's: it keeps the
    # reward's noise, sum_s mu(s) sum_s' P(s, s') Var R(s').
    at_truth = problem.objectives(problem.v_pi, table)
    assert at_truth["VE"] < 1e-20 and at_truth["BE"] < 1e-12 and at_truth["PBE"] < 1e-12
    nxt = mdp.next_state[torch.arange(mdp.n_states), target.argmax(-1)]
    noise = float((problem.mu * mdp.reward_variance[nxt]).sum())
    assert noise > 0 and at_truth["TDE"] == pytest.approx(noise, rel=1e-9)
    # Table lookup: the best approximation and the TD fixed point are v_pi itself (on the
    # states the behaviour visits); coarser tiles are not, and the TD fixed point then has the
    # larger value error.
    visited = problem.mu > 0
    for w in (problem.best_approximation(table), problem.td_fixed_point(table)):
        torch.testing.assert_close((table @ w)[visited], problem.v_pi[visited], rtol=0, atol=1e-6)
    tiles = feature_matrix(TileCoding(6, 3, 2, tile_width=2, n_tilings=2))
    best = problem.objectives(tiles @ problem.best_approximation(tiles), tiles)
    td = problem.objectives(tiles @ problem.td_fixed_point(tiles), tiles)
    assert 0 < best["VE"] < td["VE"] and td["PBE"] < 1e-9 < best["PBE"]


def test_too_large_joint_mdps_are_refused():
    with pytest.raises(ValueError, match="exact policy evaluation needs the joint MDP"):
        joint_mdp(load_config("n4_uav").scenario, n_draws=2)


@pytest.mark.slow
def test_paper_2uav_optimal_policy_and_its_distributions():
    sc = load_config("paper_2uav").scenario
    sol = oracle_vi(sc, gamma=0.9, n_draws=64)
    mdp = joint_mdp(sc, reward=sol.reward)
    pi = optimal_policy(sol)
    ev = evaluate_policy(mdp, pi, 0.9)
    torch.testing.assert_close(ev.v, sol.v, rtol=0, atol=1e-6)
    mu = on_policy_distribution(mdp, pi, "continuing")
    classes = recurrent_classes(ev.transition)
    # The greedy optimal policy ends in cycles (no hover): its long-run distribution lives on
    # them, and its average reward is the cycles' mean reward, below the best static
    # placement's (which no policy without hover can hold).
    assert bool((mu[classes.labels < 0] == 0).all())
    avg = float((mu * ev.reward).sum())
    assert 0 < avg <= float(sol.reward.max())
