"""The learning rules of deepnoma.approx.rules: known answers on small MDPs, and stacking bits.

Every learning test runs K = 3 seeds as the K members of one stacked call, M parallel streams
per member. With a constant step size alpha the iterate fluctuates around its limit by about
sqrt(alpha / M) times the noise of an update; the tests average the iterates of the run's
second half (Polyak averaging), which leaves a few hundredths (the largest error seen over 24
member-runs is given beside each tolerance), and compare with limits that lie 0.15 or more
apart, so that each test tells the right fixed point from the neighbouring ones.
"""

import pytest
import torch

from deepnoma.approx import objectives as O
from deepnoma.approx import rules as R
from deepnoma.approx.features import ValueNetwork
from deepnoma.oracles.markov_chain import (
    discounted_values,
    episodic_distribution,
    stationary_distribution,
)

F64 = torch.float64
K = 3

# ---------------------------------------------------------------------- returns by hand


def test_n_step_return_by_hand():
    rewards = torch.tensor([[[1.0, 2.0, 3.0]]], dtype=F64)
    nv = torch.tensor([[[10.0, 20.0, 4.0]]], dtype=F64)
    # 1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 4
    assert R.n_step_return(rewards, nv, 0.5).item() == 3.25
    # Stopped after the second step: 1 + 0.5 * 2 + 0.25 * 20.
    stops = torch.tensor([[[False, True, False]]])
    assert R.n_step_return(rewards, nv, 0.5, stops).item() == 7.0
    # Terminal after the first step (its bootstrap 0): the Monte Carlo return 1.
    nv0 = torch.tensor([[[0.0, 20.0, 4.0]]], dtype=F64)
    stops0 = torch.tensor([[[True, False, False]]])
    assert R.n_step_return(rewards, nv0, 0.5, stops0).item() == 1.0


def test_per_decision_return_by_hand():
    rewards = torch.tensor([[[1.0, 2.0]]], dtype=F64)
    nv = torch.tensor([[[5.0, 4.0]]], dtype=F64)  # v(S_{t+1}), v(S_{t+2})
    value = torch.tensor([[3.0]], dtype=F64)  # v(S_t)
    ones = torch.ones(1, 1, 2, dtype=F64)
    assert R.per_decision_return(rewards, nv, value, ones, 0.5).item() == pytest.approx(
        R.n_step_return(rewards, nv, 0.5).item()
    )
    # G_1 = rho_1 (2 + 0.5 * 4) + (1 - rho_1) 5; G_0 = rho_0 (1 + 0.5 G_1) + (1 - rho_0) 3.
    rho = torch.tensor([[[2.0, 0.5]]], dtype=F64)
    g1 = 0.5 * (2 + 0.5 * 4) + 0.5 * 5
    g0 = 2.0 * (1 + 0.5 * g1) + (1 - 2.0) * 3
    assert R.per_decision_return(rewards, nv, value, rho, 0.5).item() == pytest.approx(g0)
    # A first action the target policy never takes: the return is v(S_t), the error 0.
    rho[..., 0] = 0.0
    assert R.per_decision_return(rewards, nv, value, rho, 0.5).item() == 3.0


# ---------------------------------------------------------------------- a 7-state random walk
S, START = 7, 3
GROUPS = torch.tensor([0, 0, 0, 1, 1, 2, 2])  # an aggregation that cannot represent v_pi
XA = torch.zeros(S, 3, dtype=F64)
XA[torch.arange(S), GROUPS] = 1.0
XT = torch.eye(S, dtype=F64)  # table lookup


def walk_chain(p_left):
    """``P`` (substochastic: stepping off either end terminates) and ``r_pi``: -1 / +1 ends."""
    p = torch.zeros(S, S, dtype=F64)
    for s in range(S):
        if s > 0:
            p[s, s - 1] = p_left
        if s < S - 1:
            p[s, s + 1] = 1 - p_left
    r = torch.zeros(S, dtype=F64)
    r[0], r[S - 1] = -p_left, 1 - p_left
    return p, r


START_DIST = torch.zeros(S, dtype=F64)
START_DIST[START] = 1.0
P_ON, R_ON = walk_chain(0.5)
V_ON = discounted_values(P_ON, R_ON, 1.0)
MU_ON = episodic_distribution(P_ON, START_DIST)


def walk(m, t_steps, seed0, p_left=0.5):
    """``[T, K, M]`` transitions of M streams per member (member k from seed ``seed0 + k``).

    A stream that terminates restarts at the middle state; ``c`` is 0 on the terminal step.
    """
    gens = [torch.Generator().manual_seed(seed0 + k) for k in range(K)]
    s = torch.full((K, m), START)
    out = {k: [] for k in ("s", "a", "r", "s2", "c")}
    for _ in range(t_steps):
        u = torch.stack([torch.rand(m, generator=g, dtype=F64) for g in gens])
        a = (u >= p_left).long()  # 1: right
        nxt = s + 2 * a - 1
        term = (nxt < 0) | (nxt >= S)
        rew = torch.where(nxt < 0, -1.0, torch.where(nxt >= S, 1.0, 0.0)).to(F64)
        for key, val in zip(
            ("s", "a", "r", "s2", "c"),
            (s, a, rew, nxt.clamp(0, S - 1), (~term).to(F64)),
            strict=True,
        ):
            out[key].append(val)
        s = torch.where(term, START, nxt)
    return {k: torch.stack(v) for k, v in out.items()}


def polyak(step, t_steps, w):
    """Run ``w = step(t, w)`` for ``t < t_steps``; the mean of the second half's iterates."""
    total, count = torch.zeros_like(w), 0
    for t in range(t_steps):
        w = step(t, w)
        if t >= t_steps // 2:
            total, count = total + w, count + 1
    return total / count


def windows(d, t, n, x, w):
    """The n-step window from slot t: features of S_t, rewards, bootstrap values, stops."""
    sl = slice(t, t + n)
    nv = torch.stack([R.linear_value(w, x[d["s2"][i]]) * d["c"][i] for i in range(t, t + n)], -1)
    return x[d["s"][t]], d["r"][sl].permute(1, 2, 0), nv, (d["c"][sl] == 0).permute(1, 2, 0)


M, T = 64, 2000
ALPHA = 0.05


@pytest.fixture(scope="module")
def on_policy_data():
    return walk(M, T, seed0=0)


def assert_near(w, target, tol, far_from=()):
    err = (w - target).abs().amax(-1)
    assert bool((err < tol).all()), err
    for other in far_from:
        assert float((target - other).abs().max()) > 0.1  # the targets are distinguishable


def test_semi_gradient_td_converges_to_the_td_fixed_point(on_policy_data):
    d = on_policy_data
    w_td = O.td_fixed_point(XA, P_ON, R_ON, 1.0, MU_ON)
    w_mc = O.best_approximation(XA, V_ON, MU_ON)

    def step(t, w):
        nv = R.linear_value(w, XA[d["s2"][t]])
        return R.semi_gradient_td(w, XA[d["s"][t]], d["r"][t], nv, 1.0, ALPHA, d["c"][t])[0]

    w = polyak(step, T, torch.zeros(K, 3, dtype=F64))
    assert_near(w, w_td, 0.06, far_from=[w_mc])  # largest error seen: 0.031


def test_gradient_mc_converges_to_the_best_approximation(on_policy_data):
    d = on_policy_data
    # Complete returns (gamma = 1) of every step whose episode ends within the data.
    ret = torch.zeros(T, K, M, dtype=F64)
    done = torch.zeros(T, K, M, dtype=torch.bool)
    g, c = torch.zeros(K, M, dtype=F64), torch.zeros(K, M, dtype=torch.bool)
    for t in range(T - 1, -1, -1):
        g, c = d["r"][t] + d["c"][t] * g, (d["c"][t] == 0) | c
        ret[t], done[t] = g, c
    states, returns = [], []
    for k in range(K):
        keep = done[:, k].reshape(-1)
        states.append(d["s"][:, k].reshape(-1)[keep])
        returns.append(ret[:, k].reshape(-1)[keep])
    n = min(len(s) for s in states) // M * M
    states = torch.stack([s[:n] for s in states]).view(K, -1, M).transpose(0, 1)
    returns = torch.stack([r[:n] for r in returns]).view(K, -1, M).transpose(0, 1)

    def step(t, w):
        return R.gradient_mc(w, XA[states[t]], returns[t], ALPHA)[0]

    w = polyak(step, states.shape[0], torch.zeros(K, 3, dtype=F64))
    w_mc = O.best_approximation(XA, V_ON, MU_ON)
    w_td = O.td_fixed_point(XA, P_ON, R_ON, 1.0, MU_ON)
    assert_near(w, w_mc, 0.08, far_from=[w_td])  # largest error seen: 0.050


def test_lstd_gives_the_td_fixed_point(on_policy_data):
    d = on_policy_data
    flat = {k: v.transpose(0, 1).reshape(K, -1) for k, v in d.items()}
    a = torch.zeros(K, 3, 3, dtype=F64)
    b = torch.zeros(K, 3, dtype=F64)
    for part in range(4):  # the sums over four calls, as a learner would make them
        sl = slice(part * T * M // 4, (part + 1) * T * M // 4)
        a, b = R.lstd_accumulate(
            a,
            b,
            XA[flat["s"][:, sl]],
            flat["r"][:, sl],
            XA[flat["s2"][:, sl]],
            1.0,
            flat["c"][:, sl],
        )
    w = R.lstd_weights(a, b, ridge=1e-3)
    w_td = O.td_fixed_point(XA, P_ON, R_ON, 1.0, MU_ON)
    assert_near(w, w_td, 0.06, far_from=[O.best_approximation(XA, V_ON, MU_ON)])  # seen: 0.022
    # The empirical A / t approaches the exact A of the TD system.
    exact_a, _ = O.td_system(XA, P_ON, R_ON, 1.0, MU_ON)
    assert float((a[0] / (T * M) - exact_a).abs().max()) < 0.01


def test_n_step_td_interpolates_between_td_and_monte_carlo(on_policy_data):
    d = on_policy_data
    fixed = {n: O.n_step_td_fixed_point(XA, P_ON, R_ON, 1.0, MU_ON, n) for n in (1, 3, 400)}
    w_td = O.td_fixed_point(XA, P_ON, R_ON, 1.0, MU_ON)
    w_mc = O.best_approximation(XA, V_ON, MU_ON)
    # The exact n-step fixed points run from TD's (n = 1) to Monte Carlo's (n -> infinity).
    torch.testing.assert_close(fixed[1], w_td, rtol=0, atol=1e-12)
    torch.testing.assert_close(fixed[400], w_mc, rtol=0, atol=1e-9)
    n = 3

    def step(t, w):
        if t + n > T:
            return w
        x, rewards, nv, stops = windows(d, t, n, XA, w)
        return R.n_step_td(w, x, rewards, nv, 1.0, ALPHA, stops)[0]

    w = polyak(step, T, torch.zeros(K, 3, dtype=F64))
    assert_near(w, fixed[3], 0.06, far_from=[w_td])  # largest error seen: 0.031
    # One-step windows are TD(0), bit for bit.
    w0 = torch.randn(K, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    x, rewards, nv, stops = windows(d, 5, 1, XA, w0)
    one = R.n_step_td(w0, x, rewards, nv, 1.0, ALPHA, stops)[0]
    nv1 = R.linear_value(w0, XA[d["s2"][5]])
    td = R.semi_gradient_td(w0, x, d["r"][5], nv1, 1.0, ALPHA, d["c"][5])[0]
    assert torch.equal(one, td)


# The off-policy walk: behaviour fair, target steps left with 1/4 only.
P_TGT, R_TGT = walk_chain(0.25)
V_TGT = discounted_values(P_TGT, R_TGT, 1.0)


def rho_of(d):
    return torch.where(d["a"] == 1, 1.5, 0.5).to(F64)  # pi / b: right 0.75 / 0.5, left 0.25 / 0.5


def test_off_policy_td_and_per_decision_n_step_td_learn_the_target_values(on_policy_data):
    # Table lookup: the off-policy fixed point is v_pi of the target policy.
    d, rho = on_policy_data, rho_of(on_policy_data)
    alpha = 0.5  # per entry the mean step is alpha * mu(s) (M streams share the update)

    def td_step(t, w):
        nv = R.linear_value(w, XT[d["s2"][t]])
        return R.off_policy_td(w, XT[d["s"][t]], d["r"][t], nv, rho[t], 1.0, alpha, d["c"][t])[0]

    w = polyak(td_step, T, torch.zeros(K, S, dtype=F64))
    assert_near(w, V_TGT, 0.06, far_from=[V_ON])  # largest error seen: 0.026
    n = 3

    def n_step(t, w):
        if t + n > T:
            return w
        x, rewards, nv, stops = windows(d, t, n, XT, w)
        ratios = rho[t : t + n].permute(1, 2, 0)
        return R.off_policy_n_step_td(w, x, rewards, nv, ratios, 1.0, alpha, stops)[0]

    w = polyak(n_step, T, torch.zeros(K, S, dtype=F64))
    assert_near(w, V_TGT, 0.06, far_from=[V_ON])  # largest error seen: 0.030


def test_emphatic_td_converges_to_the_emphatic_fixed_point(on_policy_data):
    d, rho = on_policy_data, rho_of(on_policy_data)
    w_etd = O.emphatic_td_fixed_point(XA, P_TGT, R_TGT, 1.0, MU_ON)
    w_off = O.td_fixed_point(XA, P_TGT, R_TGT, 1.0, MU_ON)  # off-policy TD's, for contrast
    follow = torch.zeros(K, M, dtype=F64)
    w = torch.zeros(K, 3, dtype=F64)
    total, count = torch.zeros_like(w), 0
    for t in range(T):
        nv = R.linear_value(w, XA[d["s2"][t]])
        w, _, carry = R.emphatic_td(
            w, XA[d["s"][t]], d["r"][t], nv, rho[t], follow, 1.0, 0.02, continues=d["c"][t]
        )
        follow = carry * d["c"][t]  # a new episode starts with no follow-on trace
        if t >= T // 2:
            total, count = total + w, count + 1
    assert_near(total / count, w_etd, 0.03, far_from=[w_off])  # largest error seen: 0.011


# ---------------------------------------------------------------------- control
CS, CA = 4, 2  # a corridor: 4 states, left / right, -1 a step, the exit right of the last


def corridor(s, a):
    nxt = torch.where(a == 1, s + 1, (s - 1).clamp(min=0))
    term = nxt >= CS
    return nxt.clamp(max=CS - 1), torch.full(s.shape, -1.0, dtype=F64), term


def corridor_q_star(gamma):
    q = torch.zeros(CS, CA, dtype=F64)
    for _ in range(200):
        v = q.amax(1)
        new = torch.empty_like(q)
        for s in range(CS):
            for a in range(CA):
                n = s + 1 if a == 1 else max(s - 1, 0)
                new[s, a] = -1.0 + (0.0 if n >= CS else gamma * float(v[n]))
        q = new
    return q


@pytest.mark.parametrize("rule", ["q_learning", "greedy_gq"])
def test_off_policy_control_finds_q_star(rule):
    # Behaviour uniform random, table-lookup features: both converge to Q*. (Greedy-GQ's
    # gradient correction makes it a residual-gradient method here, slow when gamma P is
    # ill-conditioned: gamma = 0.5 keeps the test short.)
    gamma, m, steps = 0.5, 4, 1500
    gens = [torch.Generator().manual_seed(30 + k) for k in range(K)]
    x_of = torch.eye(CS, dtype=F64)
    s = torch.zeros(K, m, dtype=torch.long)
    w = torch.zeros(K, CA, CS, dtype=F64)
    u = torch.zeros_like(w)
    mask = torch.ones(K, m, CA, dtype=torch.bool)
    for _ in range(steps):
        a = torch.stack([torch.randint(CA, (m,), generator=g) for g in gens])
        nxt, r, term = corridor(s, a)
        cont = (~term).to(F64)
        if rule == "q_learning":
            nv = R.action_values(w, x_of[nxt])
            w, _ = R.semi_gradient_q_learning(w, x_of[s], a, r, nv, mask, gamma, 0.5, cont)
        else:
            w, u, _ = R.greedy_gq(w, u, x_of[s], a, r, x_of[nxt], mask, gamma, 0.5, 1.0, cont)
        s = torch.where(term, 0, nxt)
    q = w.transpose(1, 2)  # [K, S, A]
    assert float((q - corridor_q_star(gamma)).abs().max()) < 1e-3


EPS = 0.1


def epsilon_greedy(q, gens):
    """``[K, M]`` epsilon-greedy actions of ``q [K, M, A]`` (ties: the lowest action)."""
    m = q.shape[1]
    u = torch.stack([torch.rand(m, generator=g, dtype=F64) for g in gens])
    rnd = torch.stack([torch.randint(q.shape[-1], (m,), generator=g) for g in gens])
    return torch.where(u < EPS, rnd, q.argmax(-1))


def test_n_step_sarsa_learns_the_epsilon_greedy_optimal_values():
    gamma, n, m, steps = 0.9, 2, 8, 3000
    # The exact q of the epsilon-greedy policy around the optimal one (always right).
    pi = torch.full((CS, CA), EPS / CA, dtype=F64)
    pi[:, 1] += 1 - EPS
    p = torch.zeros(CS, CS, dtype=F64)
    for s in range(CS):
        p[s, max(s - 1, 0)] += pi[s, 0]
        if s + 1 < CS:
            p[s, s + 1] += pi[s, 1]
    v = discounted_values(p, torch.full((CS,), -1.0, dtype=F64), gamma)
    q_eps = torch.tensor(
        [
            [
                -1 + gamma * float(v[max(s - 1, 0)]),
                -1 + (gamma * float(v[s + 1]) if s + 1 < CS else 0),
            ]
            for s in range(CS)
        ],
        dtype=F64,
    )
    gens = [torch.Generator().manual_seed(40 + k) for k in range(K)]
    x_of = torch.eye(CS, dtype=F64)
    w = torch.zeros(K, CA, CS, dtype=F64)
    s = torch.zeros(K, m, dtype=torch.long)
    a = epsilon_greedy(R.action_values(w, x_of[s]), gens)
    hist, total, count = [], torch.zeros_like(w), 0
    for t in range(steps):
        nxt, r, term = corridor(s, a)
        s2 = torch.where(term, 0, nxt)
        a2 = epsilon_greedy(R.action_values(w, x_of[s2]), gens)
        hist.append((s, a, r, s2, a2, term))
        if len(hist) == n:
            rewards = torch.stack([h[2] for h in hist], -1)
            nv = torch.stack(
                [
                    torch.where(
                        h[5],
                        0.0,
                        R.action_values(w, x_of[h[3]]).gather(-1, h[4][..., None])[..., 0],
                    )
                    for h in hist
                ],
                -1,
            )
            stops = torch.stack([h[5] for h in hist], -1)
            w, _ = R.n_step_sarsa(w, x_of[hist[0][0]], hist[0][1], rewards, nv, gamma, 0.2, stops)
            hist.pop(0)
        s, a = s2, a2
        if t >= steps // 2:
            total, count = total + w, count + 1
    q = (total / count).transpose(1, 2)
    assert bool((q.argmax(-1) == 1).all())  # the greedy policy is optimal: always right
    assert float((q - q_eps).abs().max()) < 0.15  # largest error seen: 0.072


def test_differential_n_step_sarsa_learns_the_average_reward():
    # Two states; "stay" (action 0) earns 1 in state 0 and 2 in state 1, "switch" earns 0.
    # Optimal: switch to state 1 and stay. The epsilon-greedy version's exact average reward
    # comes from its stationary distribution.
    pi = torch.tensor([[EPS / 2, 1 - EPS / 2], [1 - EPS / 2, EPS / 2]], dtype=F64)
    p = torch.tensor([[pi[0, 0], pi[0, 1]], [pi[1, 1], pi[1, 0]]], dtype=F64)
    mu = stationary_distribution(p, torch.tensor([1.0, 0.0], dtype=F64))
    r_bar = float(mu[0] * pi[0, 0] * 1.0 + mu[1] * pi[1, 0] * 2.0)
    n, m, steps = 2, 8, 3000
    gens = [torch.Generator().manual_seed(50 + k) for k in range(K)]
    x_of = torch.eye(2, dtype=F64)
    w = torch.zeros(K, 2, 2, dtype=F64)
    avg = torch.zeros(K, dtype=F64)
    s = torch.zeros(K, m, dtype=torch.long)
    a = epsilon_greedy(R.action_values(w, x_of[s]), gens)
    hist, total, count = [], torch.zeros(K, dtype=F64), 0
    for t in range(steps):
        r = torch.where(a == 0, torch.where(s == 0, 1.0, 2.0), 0.0).to(F64)
        s2 = torch.where(a == 0, s, 1 - s)
        a2 = epsilon_greedy(R.action_values(w, x_of[s2]), gens)
        hist.append((s, a, r, s2, a2))
        if len(hist) == n:
            rewards = torch.stack([h[2] for h in hist], -1)
            nv = torch.stack(
                [R.action_values(w, x_of[h[3]]).gather(-1, h[4][..., None])[..., 0] for h in hist],
                -1,
            )
            w, avg, _ = R.differential_n_step_sarsa(
                w, avg, x_of[hist[0][0]], hist[0][1], rewards, nv, 0.1, 0.01
            )
            hist.pop(0)
        s, a = s2, a2
        if t >= steps // 2:
            total, count = total + avg, count + 1
    assert bool((w.argmax(1) == torch.tensor([1, 0])).all())  # switch in 0, stay in 1
    assert float(((total / count) - r_bar).abs().max()) < 0.02  # largest error seen: 0.007


# ---------------------------------------------------------------------- a small network
def test_value_network_gradients_and_learning():
    net = ValueNetwork(S, 1, 1, hidden=(8,))  # a 7 x 1 grid: the random walk's positions
    w = net.initial_parameters([0, 1, 2])
    cells = torch.randint(S, (K, 5, 1), generator=torch.Generator().manual_seed(0))
    value, grad = net.value_and_gradient(w, cells)
    assert grad.shape == (K, 5, net.n_parameters)
    for k in range(K):  # against autograd of the module itself, state by state
        torch.nn.utils.vector_to_parameters(w[k], net.parameters())
        for j in range(5):
            net.zero_grad()
            out = net(cells[k, j])
            out.backward()
            auto = torch.nn.utils.parameters_to_vector([p.grad for p in net.parameters()])
            torch.testing.assert_close(out.detach(), value[k, j], rtol=0, atol=1e-15)
            torch.testing.assert_close(auto, grad[k, j], rtol=0, atol=1e-15)
    # Semi-gradient TD(0) through the network (its gradient as the features) fits v_pi better
    # than the aggregation's best approximation can (seeds 0-8: VE 0.0001-0.007 against 0.022).
    m, steps = 32, 800
    d = walk(m, steps, seed0=7)
    for t in range(steps):
        both = torch.cat([d["s"][t], d["s2"][t]], dim=1).unsqueeze(-1)  # S_t and S_t+1 at once
        v_all, x_all = net.value_and_gradient(w, both)
        alpha = 0.5 / (1 + t / 200)
        w, _ = R.semi_gradient_td(
            w, x_all[:, :m], d["r"][t], v_all[:, m:], 1.0, alpha, d["c"][t], value=v_all[:, :m]
        )
    every = torch.arange(S).view(1, S, 1).expand(K, S, 1)
    ve = [O.value_error(net.value(w, every)[k], V_ON, MU_ON) for k in range(K)]
    best_aggregate = O.value_error(XA @ O.best_approximation(XA, V_ON, MU_ON), V_ON, MU_ON)
    assert max(ve) < 0.5 * best_aggregate, (ve, best_aggregate)


# ---------------------------------------------------------------------- stacking bits
def _inputs(k, m, f, a, n, seed):
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape):
        return torch.randn(*shape, generator=g, dtype=F64)

    return {
        "w": rnd(k, f),
        "v": rnd(k, f),
        "wq": rnd(k, a, f),
        "uq": rnd(k, a, f),
        "x": rnd(k, m, f),
        "x2": rnd(k, m, f),
        "r": rnd(k, m),
        "nv": rnd(k, m),
        "rho": rnd(k, m).abs(),
        "cont": (torch.rand(k, m, generator=g) > 0.2).to(F64),
        "act": torch.randint(a, (k, m), generator=g),
        "mask": torch.rand(k, m, a, generator=g) > 0.3,
        "rw": rnd(k, m, n),
        "nvw": rnd(k, m, n),
        "rhow": rnd(k, m, n).abs(),
        "stops": torch.rand(k, m, n, generator=g) > 0.7,
        "fo": rnd(k, m).abs(),
        "avg": rnd(k),
        "a": rnd(k, f, f),
        "b": rnd(k, f),
        "alpha": rnd(k).abs() * 0.1,
    }


def _mask_fix(i):
    i["mask"][..., 0] = True  # at least one allowed action per row
    return i


RULES = {
    "linear_value": lambda i: R.linear_value(i["w"], i["x"]),
    "action_values": lambda i: R.action_values(i["wq"], i["x"]),
    "n_step_return": lambda i: R.n_step_return(i["rw"], i["nvw"], 0.9, i["stops"]),
    "per_decision_return": lambda i: R.per_decision_return(
        i["rw"], i["nvw"], i["nv"], i["rhow"], 0.9, i["stops"]
    ),
    "semi_gradient_step": lambda i: R.semi_gradient_step(i["w"], i["x"], i["r"], 0.1, i["rho"]),
    "gradient_mc": lambda i: R.gradient_mc(i["w"], i["x"], i["r"], 0.1),
    "gradient_mc_alpha_per_member": lambda i: R.gradient_mc(i["w"], i["x"], i["r"], i["alpha"]),
    "semi_gradient_td": lambda i: R.semi_gradient_td(
        i["w"], i["x"], i["r"], i["nv"], 0.9, 0.1, i["cont"]
    ),
    "n_step_td": lambda i: R.n_step_td(i["w"], i["x"], i["rw"], i["nvw"], 0.9, 0.1, i["stops"]),
    "lstd_accumulate": lambda i: R.lstd_accumulate(
        i["a"], i["b"], i["x"], i["r"], i["x2"], 0.9, i["cont"]
    ),
    "lstd_weights": lambda i: R.lstd_weights(i["a"] @ i["a"].transpose(1, 2), i["b"], 1e-2),
    "off_policy_td": lambda i: R.off_policy_td(
        i["w"], i["x"], i["r"], i["nv"], i["rho"], 0.9, 0.1, i["cont"]
    ),
    "off_policy_n_step_td": lambda i: R.off_policy_n_step_td(
        i["w"], i["x"], i["rw"], i["nvw"], i["rhow"], 0.9, 0.1, i["stops"]
    ),
    "tdc": lambda i: R.tdc(
        i["w"], i["v"], i["x"], i["r"], i["x2"], 0.9, 0.1, 0.2, i["rho"], i["cont"]
    ),
    "gtd2": lambda i: R.gtd2(
        i["w"], i["v"], i["x"], i["r"], i["x2"], 0.9, 0.1, 0.2, i["rho"], i["cont"]
    ),
    "emphatic_td": lambda i: R.emphatic_td(
        i["w"], i["x"], i["r"], i["nv"], i["rho"], i["fo"], 0.9, 0.1, continues=i["cont"]
    ),
    "semi_gradient_q_learning": lambda i: R.semi_gradient_q_learning(
        i["wq"], i["x"], i["act"], i["r"], R.action_values(i["wq"], i["x2"]), i["mask"], 0.9, 0.1
    ),
    "greedy_gq": lambda i: R.greedy_gq(
        i["wq"], i["uq"], i["x"], i["act"], i["r"], i["x2"], i["mask"], 0.9, 0.1, 0.2, i["cont"]
    ),
    "n_step_sarsa": lambda i: R.n_step_sarsa(
        i["wq"], i["x"], i["act"], i["rw"], i["nvw"], 0.9, 0.1, i["stops"]
    ),
    "differential_n_step_sarsa": lambda i: R.differential_n_step_sarsa(
        i["wq"], i["avg"], i["x"], i["act"], i["rw"], i["nvw"], 0.1, 0.01, i["stops"]
    ),
}


def _as_tuple(out):
    return out if isinstance(out, tuple) else (out,)


@pytest.mark.parametrize("shape", [(4, 1, 3, 2, 1), (3, 37, 11, 5, 3), (2, 700, 40, 4, 2)])
@pytest.mark.parametrize("name", sorted(RULES))
def test_k_members_equal_k_one_member_calls_bit_for_bit(name, shape):
    k, m, f, a, n = shape
    inputs = _mask_fix(_inputs(k, m, f, a, n, seed=sorted(RULES).index(name)))
    together = _as_tuple(RULES[name](inputs))
    for j in range(k):
        alone = _as_tuple(RULES[name]({key: v[j : j + 1] for key, v in inputs.items()}))
        for got, want in zip(together, alone, strict=True):
            assert torch.equal(got[j : j + 1], want), name


def test_value_network_stacked_equals_alone():
    net = ValueNetwork(5, 4, 2, hidden=(16, 8))
    w = net.initial_parameters([3, 4, 5])
    cells = torch.randint(20, (3, 33, 2), generator=torch.Generator().manual_seed(1))
    v, g = net.value_and_gradient(w, cells)
    for j in range(3):
        v1, g1 = net.value_and_gradient(w[j : j + 1], cells[j : j + 1])
        assert torch.equal(v[j : j + 1], v1) and torch.equal(g[j : j + 1], g1)
        assert torch.equal(
            net.value(w[j : j + 1], cells[j : j + 1]), net.value(w, cells)[j : j + 1]
        )
    # The same seed gives the same parameters, whatever the other members.
    assert torch.equal(net.initial_parameters([4]), w[1:2])


def test_terminal_next_states_need_no_allowed_action():
    i = _mask_fix(_inputs(2, 3, 4, 2, 2, seed=0))
    mask = i["mask"].clone()
    mask[:, 0] = False  # stream 0 terminates: nothing is allowed there
    cont = torch.ones(2, 3, dtype=F64)
    cont[:, 0] = 0.0
    nv = R.action_values(i["wq"], i["x2"])
    w, delta = R.semi_gradient_q_learning(
        i["wq"], i["x"], i["act"], i["r"], nv, mask, 0.9, 0.1, cont
    )
    w2, u2, delta2 = R.greedy_gq(
        i["wq"], i["uq"], i["x"], i["act"], i["r"], i["x2"], mask, 0.9, 0.1, 0.2, cont
    )
    for t in (w, delta, w2, u2, delta2):
        assert bool(torch.isfinite(t).all())
    q_taken = R.action_values(i["wq"], i["x"]).gather(-1, i["act"][..., None])[..., 0]
    torch.testing.assert_close(delta[:, 0], i["r"][:, 0] - q_taken[:, 0], rtol=0, atol=0)


def test_bad_shapes_are_refused():
    i = _inputs(2, 3, 4, 2, 2, seed=0)
    with pytest.raises(ValueError, match="must lead with"):
        R.semi_gradient_td(i["w"], i["x"][:, :2], i["r"], i["nv"], 0.9, 0.1)
    with pytest.raises(ValueError, match="per-member step size"):
        R.gradient_mc(i["w"], i["x"], i["r"], torch.ones(3, dtype=F64))
