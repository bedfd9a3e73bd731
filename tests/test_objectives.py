"""The exact objectives of deepnoma.approx.objectives against a hand-computed 3-state MDP.

The expected numbers are computed here from the definitions, state by state, in exact rational
arithmetic (``fractions.Fraction``), not with the module's matrix code.
"""

from fractions import Fraction as Fr

import pytest
import scipy.sparse as sp
import torch

from deepnoma.approx import objectives as O
from deepnoma.oracles.markov_chain import discounted_values, stationary_distribution

# A continuing 3-state chain: 0 -> 1; 1 -> 1 or 2 (1/2 each); 2 -> 0. The reward of a step is
# that of the state reached: R = (1, 0, 2). gamma = 1/2.
P = [[Fr(0), Fr(1), Fr(0)], [Fr(0), Fr(1, 2), Fr(1, 2)], [Fr(1), Fr(0), Fr(0)]]
R_NEXT = [Fr(1), Fr(0), Fr(2)]
GAMMA = Fr(1, 2)
# Features (rank 2 on 3 states, so the approximations differ) and weights.
X = [[Fr(1), Fr(0)], [Fr(1), Fr(1)], [Fr(0), Fr(1)]]
W = [Fr(1), Fr(2)]
S, F = 3, 2

# By hand: r_pi = (R(1), (R(1) + R(2)) / 2, R(0)) = (0, 1, 1); the stationary distribution
# solves mu_1 = mu_0 + mu_1 / 2, mu_2 = mu_1 / 2, mu_0 = mu_2: mu = (1/4, 1/2, 1/4); and
# v = r + gamma P v gives v_0 = v_1 / 2, v_2 = 1 + v_0, v_1 = 1 + (v_1 + v_2) / 4, so
# v_1 = 20/11, v_0 = 10/11, v_2 = 16/11.
R_PI = [Fr(0), Fr(1), Fr(1)]
MU = [Fr(1, 4), Fr(1, 2), Fr(1, 4)]
V_PI = [Fr(10, 11), Fr(20, 11), Fr(16, 11)]


def t(rows):
    return torch.tensor([[float(v) for v in r] for r in rows], dtype=torch.float64)


def tv(v):
    return torch.tensor([float(x) for x in v], dtype=torch.float64)


def dot(a, b):
    return sum((x * y for x, y in zip(a, b, strict=True)), Fr(0))


def v_hat(w):
    return [dot(X[s], w) for s in range(S)]


def bellman_vector(w):
    vh = v_hat(w)
    return [R_PI[s] + GAMMA * dot(P[s], vh) - vh[s] for s in range(S)]


def weighted_projection_weights(target, mu):
    """argmin_w sum mu (target - Xw)^2 by the 2x2 normal equations and Cramer's rule."""
    g = [[sum(mu[s] * X[s][i] * X[s][j] for s in range(S)) for j in range(F)] for i in range(F)]
    h = [sum(mu[s] * X[s][i] * target[s] for s in range(S)) for i in range(F)]
    det = g[0][0] * g[1][1] - g[0][1] * g[1][0]
    return [(h[0] * g[1][1] - g[0][1] * h[1]) / det, (g[0][0] * h[1] - h[0] * g[1][0]) / det]


def test_the_hand_numbers_are_right():
    # The hand-derived r_pi, mu and v_pi satisfy their defining equations exactly.
    assert [dot(P[s], R_NEXT) for s in range(S)] == R_PI
    assert [sum(MU[s] * P[s][j] for s in range(S)) for j in range(S)] == MU
    assert [R_PI[s] + GAMMA * dot(P[s], V_PI) for s in range(S)] == V_PI


@pytest.mark.parametrize("form", ["dense", "scipy", "torch_sparse"])
def test_chain_quantities_match_the_hand_values(form):
    p = t(P)
    if form == "scipy":
        p = sp.csr_array(p.numpy())
    elif form == "torch_sparse":
        p = p.to_sparse()
    v = discounted_values(p, tv(R_PI), float(GAMMA))
    torch.testing.assert_close(v, tv(V_PI), rtol=0, atol=1e-12)
    mu = stationary_distribution(p, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(mu, tv(MU), rtol=0, atol=1e-12)
    torch.testing.assert_close(O.expected_reward(p, tv(R_NEXT)), tv(R_PI), rtol=0, atol=1e-15)


def test_value_bellman_and_projected_bellman_errors():
    p, x, w, mu = t(P), t(X), tv(W), tv(MU)
    vh = v_hat(W)
    ve = sum(MU[s] * (V_PI[s] - vh[s]) ** 2 for s in range(S))
    assert O.value_error(x @ w, tv(V_PI), mu) == pytest.approx(float(ve), abs=1e-13)
    d = bellman_vector(W)
    torch.testing.assert_close(
        O.bellman_error_vector(x @ w, p, tv(R_PI), float(GAMMA)), tv(d), rtol=0, atol=1e-13
    )
    be = sum(MU[s] * d[s] ** 2 for s in range(S))
    assert O.bellman_error(x @ w, p, tv(R_PI), float(GAMMA), mu) == pytest.approx(
        float(be), abs=1e-13
    )
    u = weighted_projection_weights(d, MU)
    proj = v_hat(u)
    pbe = sum(MU[s] * proj[s] ** 2 for s in range(S))
    got = O.projected_bellman_error(w, x, p, tv(R_PI), float(GAMMA), mu)
    assert got == pytest.approx(float(pbe), abs=1e-13)
    assert 0 < got < float(be)  # the projection only shortens the Bellman error here


def test_td_error_objective_with_and_without_reward_noise():
    p, x, w, mu = t(P), t(X), tv(W), tv(MU)
    vh = v_hat(W)
    var = [Fr(3), Fr(0), Fr(1, 2)]  # variance of the reward of reaching each state
    exact = sum(
        MU[s] * P[s][j] * ((R_NEXT[j] + GAMMA * vh[j] - vh[s]) ** 2)
        for s in range(S)
        for j in range(S)
    )
    noise = sum(MU[s] * P[s][j] * var[j] for s in range(S) for j in range(S))
    got = O.td_error_objective(x @ w, p, tv(R_NEXT), float(GAMMA), mu)
    assert got == pytest.approx(float(exact), abs=1e-13)
    noisy = O.td_error_objective(x @ w, p, tv(R_NEXT), float(GAMMA), mu, tv(var))
    assert noisy == pytest.approx(float(exact + noise), abs=1e-13)
    # The same reward given per (s, s') pair.
    pair = t([[R_NEXT[j] for j in range(S)] for _ in range(S)])
    assert O.td_error_objective(x @ w, p, pair, float(GAMMA), mu) == pytest.approx(got, abs=1e-13)
    # A reward that depends on where the step starts too: R(s, s') = R(s') + s.
    pair2 = [[R_NEXT[j] + s for j in range(S)] for s in range(S)]
    exact2 = sum(
        MU[s] * P[s][j] * ((pair2[s][j] + GAMMA * vh[j] - vh[s]) ** 2)
        for s in range(S)
        for j in range(S)
    )
    got2 = O.td_error_objective(x @ w, p, t(pair2), float(GAMMA), mu)
    assert got2 == pytest.approx(float(exact2), abs=1e-13)
    # With a deterministic reward and deterministic moves TDE would equal BE; here state 1's
    # move is random, so TDE exceeds BE (the TD error's variance, 11.5).
    assert got > O.bellman_error(x @ w, p, tv(R_PI), float(GAMMA), mu)


def test_best_approximation_and_td_fixed_point():
    p, x, mu = t(P), t(X), tv(MU)
    best = weighted_projection_weights(V_PI, MU)
    torch.testing.assert_close(O.best_approximation(x, tv(V_PI), mu), tv(best), rtol=0, atol=1e-12)
    # TD fixed point by hand: A = X^T D (X - gamma P X), b = X^T D r.
    px = [[dot(P[s], [X[j][i] for j in range(S)]) for i in range(F)] for s in range(S)]
    a = [
        [sum(MU[s] * X[s][i] * (X[s][j] - GAMMA * px[s][j]) for s in range(S)) for j in range(F)]
        for i in range(F)
    ]
    b = [sum(MU[s] * X[s][i] * R_PI[s] for s in range(S)) for i in range(F)]
    det = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    w_td = [(b[0] * a[1][1] - a[0][1] * b[1]) / det, (a[0][0] * b[1] - b[0] * a[1][0]) / det]
    got = O.td_fixed_point(x, p, tv(R_PI), float(GAMMA), mu)
    torch.testing.assert_close(got, tv(w_td), rtol=0, atol=1e-12)
    assert w_td != best  # the two solutions differ on these features
    # The TD fixed point zeroes the projected Bellman error; the best approximation does not.
    assert O.projected_bellman_error(got, x, p, tv(R_PI), float(GAMMA), mu) < 1e-24
    assert O.projected_bellman_error(tv(best), x, p, tv(R_PI), float(GAMMA), mu) > 1e-4
    # ... and the best approximation has the lower value error (it minimizes it).
    ve_td = O.value_error(x @ got, tv(V_PI), mu)
    assert O.value_error(x @ tv(best), tv(V_PI), mu) < ve_td
    # n-step fixed points: n = 1 is TD's, and they tend to the best approximation.
    one = O.n_step_td_fixed_point(x, p, tv(R_PI), float(GAMMA), mu, 1)
    torch.testing.assert_close(one, got, rtol=0, atol=1e-12)
    far = O.n_step_td_fixed_point(x, p, tv(R_PI), float(GAMMA), mu, 60)
    torch.testing.assert_close(far, tv(best), rtol=0, atol=1e-12)


def test_expected_updates_by_hand():
    p, x, w, mu = t(P), t(X), tv(W), tv(MU)
    alpha, beta = Fr(1, 10), Fr(1, 4)
    d = bellman_vector(W)
    expect = [W[i] + alpha * sum(MU[s] * d[s] * X[s][i] for s in range(S)) for i in range(F)]
    got = O.expected_td_update(w, x, p, tv(R_PI), float(GAMMA), mu, float(alpha))
    torch.testing.assert_close(got, tv(expect), rtol=0, atol=1e-13)
    v2 = [Fr(1, 3), Fr(-1)]
    xv = v_hat(v2)
    px = [[dot(P[s], [X[j][i] for j in range(S)]) for i in range(F)] for s in range(S)]
    ew = [
        W[i] + alpha * sum(MU[s] * (d[s] * X[s][i] - GAMMA * px[s][i] * xv[s]) for s in range(S))
        for i in range(F)
    ]
    ev = [v2[i] + beta * sum(MU[s] * (d[s] - xv[s]) * X[s][i] for s in range(S)) for i in range(F)]
    gw, gv = O.expected_tdc_update(
        w, tv(v2), x, p, tv(R_PI), float(GAMMA), mu, float(alpha), float(beta)
    )
    torch.testing.assert_close(gw, tv(ew), rtol=0, atol=1e-13)
    torch.testing.assert_close(gv, tv(ev), rtol=0, atol=1e-13)


def test_emphasis_and_the_emphatic_fixed_point():
    p, x = t(P), t(X)
    # On-policy with interest 1, the emphasis is mu / (1 - gamma) and emphatic TD's fixed point
    # is the TD fixed point.
    m = O.emphasis(p, float(GAMMA), tv(MU))
    torch.testing.assert_close(m, tv([u / (1 - GAMMA) for u in MU]), rtol=0, atol=1e-12)
    torch.testing.assert_close(
        O.emphatic_td_fixed_point(x, p, tv(R_PI), float(GAMMA), tv(MU)),
        O.td_fixed_point(x, p, tv(R_PI), float(GAMMA), tv(MU)),
        rtol=0,
        atol=1e-12,
    )
    # Off the stationary distribution (a uniform behaviour weighting), by hand:
    # m = mu_b * i + gamma P^T m.
    mu_b = [Fr(1, 3)] * 3
    interest = [Fr(1), Fr(0), Fr(2)]
    # m_0 = 1/3 + m_2 / 2, m_1 = (m_0 + m_1 / 2) / 2, m_2 = 2/3 + m_1 / 4: m_1 = 2 m_0 / 3,
    # m_0 = 2/3 + m_0 / 12, so m_0 = 8/11, m_1 = 16/33, m_2 = 26/33.
    hand = [Fr(8, 11), Fr(16, 33), Fr(26, 33)]
    assert [
        mu_b[j] * interest[j] + GAMMA * sum(P[s][j] * hand[s] for s in range(S)) for j in range(S)
    ] == hand
    got = O.emphasis(p, float(GAMMA), tv(mu_b), tv(interest))
    torch.testing.assert_close(got, tv(hand), rtol=0, atol=1e-12)


def test_rank_deficient_features_and_bad_weights():
    # Two identical feature columns: the projection is still exact (minimum-norm weights).
    mu = tv(MU)
    x = torch.tensor([[1.0, 1.0], [2.0, 2.0], [0.0, 0.0]], dtype=torch.float64)
    w = O.best_approximation(x, tv(V_PI), mu)
    torch.testing.assert_close(w[0], w[1])
    # The best multiple of (1, 2, 0): sum mu x v / sum mu x^2.
    c = (MU[0] * V_PI[0] + MU[1] * 2 * V_PI[1]) / (MU[0] + 4 * MU[1])
    torch.testing.assert_close(x @ w, tv([c, 2 * c, 0]), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="mu must be"):
        O.value_error(x @ w, tv(V_PI), torch.tensor([0.5, -0.5, 1.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="sums to"):
        O.bellman_error(tv(V_PI), torch.ones(3, 3, dtype=torch.float64), tv(R_PI), 0.5, mu)


# ---------------------------------------------------------------------- truncated episodes
# Episodes of L = 3 steps from state 0 on the chain above: d_0 = (1, 0, 0), d_1 = d_0 P =
# (0, 1, 0), d_2 = d_1 P = (0, 1/2, 1/2).
L = 3
VISITS = [[Fr(1), Fr(0), Fr(0)], [Fr(0), Fr(1), Fr(0)], [Fr(0), Fr(1, 2), Fr(1, 2)]]


def mat_vec(m, v):
    return [dot(row, v) for row in m]


def solve2(a, b):
    det = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    return [(b[0] * a[1][1] - a[0][1] * b[1]) / det, (a[0][0] * b[1] - b[0] * a[1][0]) / det]


def episodic_normal_equations(n, bootstrap_at_end):
    """``A w = b`` of the summed expected n-step update, state by state, from the definitions.

    The window of a state visited at step t holds h = min(n, L - t) rewards; its expected
    target is sum_{i<h} gamma^i (P^i r)(s) + c gamma^h (P^h X w)(s), with c = 0 where the
    window reached the episode's end and does not bootstrap there.
    """
    powers = [[[Fr(int(i == j)) for j in range(S)] for i in range(S)]]  # P^0
    for _ in range(L):
        prev = powers[-1]
        powers.append(
            [[dot(prev[i], [P[k][j] for k in range(S)]) for j in range(S)] for i in range(S)]
        )
    a = [[Fr(0)] * F for _ in range(F)]
    b = [Fr(0)] * F
    for t_step in range(L):
        h = min(n or L, L - t_step)
        c = 1 if bootstrap_at_end or t_step + h < L else 0
        for s in range(S):
            d = VISITS[t_step][s]
            if d == 0:
                continue
            ret = sum(GAMMA**i * dot(powers[i][s], R_PI) for i in range(h))
            boot_x = [
                c * GAMMA**h * dot(powers[h][s], [X[k][f] for k in range(S)]) for f in range(F)
            ]
            for i in range(F):
                b[i] += d * X[s][i] * ret
                for j in range(F):
                    a[i][j] += d * X[s][i] * (X[s][j] - boot_x[j])
    return a, b


@pytest.mark.parametrize(
    ("n", "bootstrap"), [(1, True), (2, True), (2, False), (None, False), (None, True)]
)
def test_the_episodic_fixed_points_by_hand(n, bootstrap):
    want = solve2(*episodic_normal_equations(n, bootstrap))
    got = O.episodic_fixed_point(t(X), t(P), tv(R_PI), float(GAMMA), t(VISITS), n, bootstrap)
    torch.testing.assert_close(got, tv(want), rtol=0, atol=1e-12)


def test_the_episodic_td_fixed_point_is_td_s_under_the_summed_visits():
    # One-step windows bootstrap everywhere: the TD fixed point weighted by the visits' sum.
    summed = [sum(VISITS[t_step][s] for t_step in range(L)) for s in range(S)]
    got = O.episodic_fixed_point(t(X), t(P), tv(R_PI), float(GAMMA), t(VISITS), 1)
    want = O.td_fixed_point(t(X), t(P), tv(R_PI), float(GAMMA), tv(summed))
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    # Monte Carlo on these 3-step episodes is not the best approximation of v_pi: the states of
    # the last step see one reward only.
    mc = O.episodic_fixed_point(t(X), t(P), tv(R_PI), float(GAMMA), t(VISITS), None, False)
    best = O.best_approximation(t(X), tv(V_PI), tv([v / L for v in summed]))
    assert (mc - best).abs().max() > 0.1


def test_monte_carlo_on_long_episodes_tends_to_the_best_approximation():
    # From the stationary distribution, episodes of 60 steps at gamma 1/2: every state sees
    # its return to within gamma^k of v_pi except on the last k steps, a share k / 60.
    p, mu = t(P), tv(MU)
    visits = torch.stack([mu] * 60)
    mc = O.episodic_fixed_point(t(X), p, tv(R_PI), 0.5, visits, None, False)
    best = O.best_approximation(t(X), tv(V_PI), mu)
    assert (mc - best).abs().max() < 0.05
    short = O.episodic_fixed_point(t(X), p, tv(R_PI), 0.5, visits[:6], None, False)
    assert (short - best).abs().max() > 3 * (mc - best).abs().max()


def test_the_episodic_emphasis_by_hand():
    # f_0 = d_0, f_t = d_t + gamma P^T f_{t-1}: the follow-on trace restarts with each episode.
    f = list(VISITS[0])
    total = list(f)
    for t_step in range(1, L):
        f = [VISITS[t_step][j] + GAMMA * sum(P[s][j] * f[s] for s in range(S)) for j in range(S)]
        total = [a + b for a, b in zip(total, f, strict=True)]
    got = O.episodic_emphasis(t(P), float(GAMMA), t(VISITS))
    torch.testing.assert_close(got, tv(total), rtol=0, atol=1e-13)
    interest = [Fr(1), Fr(0), Fr(2)]
    f = [VISITS[0][j] * interest[j] for j in range(S)]
    total = list(f)
    for t_step in range(1, L):
        f = [
            VISITS[t_step][j] * interest[j] + GAMMA * sum(P[s][j] * f[s] for s in range(S))
            for j in range(S)
        ]
        total = [a + b for a, b in zip(total, f, strict=True)]
    got = O.episodic_emphasis(t(P), float(GAMMA), t(VISITS), tv(interest))
    torch.testing.assert_close(got, tv(total), rtol=0, atol=1e-13)


def test_the_visits_of_each_step():
    from deepnoma.oracles.markov_chain import expected_visits, visits_by_step

    got = visits_by_step(t(P), tv(VISITS[0]), L)
    torch.testing.assert_close(got, t(VISITS), rtol=0, atol=0)
    torch.testing.assert_close(got.sum(0), expected_visits(t(P), tv(VISITS[0]), L), rtol=0, atol=0)
    with pytest.raises(ValueError, match="n_steps must be >= 1"):
        visits_by_step(t(P), tv(VISITS[0]), 0)
    with pytest.raises(ValueError, match=r"visits must be \[L, 3\]"):
        O.episodic_fixed_point(t(X), t(P), tv(R_PI), 0.5, tv(MU), 1)
