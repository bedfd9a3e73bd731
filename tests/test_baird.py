"""Baird's counterexample (Sutton & Barto, Example 11.1): the book's qualitative results.

Semi-gradient off-policy TD(0) and semi-gradient DP diverge from w = (1, 1, 1, 1, 1, 1, 10, 1)
(Figure 11.2: alpha = 0.01, 1000 steps or sweeps); TDC drives the projected Bellman error
towards zero (Figure 11.5: alpha = 0.005, beta = 0.05, 1000 steps), and so does GTD2.
"""

import math

import pytest
import torch

from deepnoma.approx import objectives as O
from deepnoma.approx import rules as R
from deepnoma.envs.baird import (
    DASHED,
    LOWER,
    SOLID,
    BairdCounterexample,
    baird_mdp,
    behaviour_actions,
    importance_ratio,
)

MDP = baird_mdp()
X = MDP.features
SEEDS = range(5)
STEPS = 1000  # the book's number of steps and sweeps


def pbe(w):
    return O.projected_bellman_error(w, X, MDP.target_transition, MDP.reward, MDP.gamma, MDP.mu)


def test_the_model():
    assert torch.linalg.matrix_rank(X) == 7  # the 7 states' feature vectors are independent
    assert X[0].tolist() == [2, 0, 0, 0, 0, 0, 0, 1]
    assert X[LOWER].tolist() == [0, 0, 0, 0, 0, 0, 1, 2]
    assert importance_ratio(torch.tensor([DASHED, SOLID])).tolist() == [0.0, 7.0]
    # v_pi = 0 is representable (w = 0) and there PBE = BE = VE = 0; the start is far from it.
    zero = torch.zeros(8, dtype=torch.float64)
    assert pbe(zero) == 0.0
    assert math.sqrt(pbe(MDP.initial_weights)) > 8.0
    # The behaviour policy's next state is uniform from every state (its mu is uniform).
    behaviour = (6 / 7) * torch.cat([torch.full((6,), 1 / 6), torch.zeros(1)]) + (1 / 7) * (
        torch.arange(7) == LOWER
    )
    torch.testing.assert_close(MDP.behaviour_transition[3].float(), behaviour.float())


def test_the_env_moves_and_draws_reproducibly():
    env = BairdCounterexample(batch_size=4096, seed=1)
    state, _ = env.reset()
    g = torch.Generator().manual_seed(2)
    counts = torch.zeros(7)
    for _ in range(20):
        a = behaviour_actions((4096,), g)
        nxt, reward, term, trunc, _ = env.step(a)
        assert bool((nxt[a == SOLID] == LOWER).all()) and bool((nxt[a == DASHED] < LOWER).all())
        assert not bool(term.any() | trunc.any()) and bool((reward == 0).all())
        counts += torch.bincount(nxt, minlength=7)
    share = counts / counts.sum()
    assert float((share - 1 / 7).abs().max()) < 0.01  # the behaviour's uniform distribution
    again = BairdCounterexample(batch_size=4096, seed=1)
    assert torch.equal(again.reset()[0], state)
    with pytest.raises(ValueError, match="dashed"):
        env.step(torch.full((4096,), 2))


def run(rule):
    """``STEPS`` on-line transitions (M = 1) from the book's start, one member per seed.

    The seeds are the K members of one stacked call: member k sees its own env and behaviour
    draws, and the rules never mix members (tests/test_approx_rules.py checks the bits).
    """
    envs = [BairdCounterexample(seed=seed) for seed in SEEDS]
    gens = [torch.Generator().manual_seed(1000 + seed) for seed in SEEDS]
    state = torch.cat([env.reset()[0] for env in envs])
    k = len(envs)
    w = MDP.initial_weights.expand(k, 8).clone()
    v = torch.zeros(k, 8, dtype=torch.float64)
    for _ in range(STEPS):
        a = torch.cat([behaviour_actions((1,), g) for g in gens])
        nxt = torch.cat([env.step(a[i : i + 1])[0] for i, env in enumerate(envs)])
        x, x2 = X[state].view(k, 1, 8), X[nxt].view(k, 1, 8)
        rho, r = importance_ratio(a).view(k, 1), torch.zeros(k, 1, dtype=torch.float64)
        if rule == "td":
            w, _ = R.off_policy_td(w, x, r, R.linear_value(w, x2), rho, MDP.gamma, 0.01)
        elif rule == "tdc":
            w, v, _ = R.tdc(w, v, x, r, x2, MDP.gamma, 0.005, 0.05, rho=rho)
        else:
            w, v, _ = R.gtd2(w, v, x, r, x2, MDP.gamma, 0.005, 0.05, rho=rho)
        state = nxt
    return w


def test_semi_gradient_off_policy_td_diverges():
    # From |w0| = 10.3 the weights grow past 100 within the book's 1000 steps on every seed
    # (seeds 0-29 end between 280 and 650), and the projected Bellman error grows too.
    for w in run("td"):
        assert float(w.norm()) > 100.0
        assert math.sqrt(pbe(w)) > math.sqrt(pbe(MDP.initial_weights))


def test_semi_gradient_dp_diverges():
    w = MDP.initial_weights.clone()
    norms = []
    for _ in range(STEPS):
        w = O.expected_td_update(
            w, X, MDP.target_transition, MDP.reward, MDP.gamma, MDP.mu, alpha=0.01
        )
        norms.append(float(w.norm()))
    assert norms[-1] > 100.0
    assert all(b > a for a, b in zip(norms[-200:], norms[-199:], strict=False))  # still growing


@pytest.mark.parametrize("rule", ["tdc", "gtd2"])
def test_gradient_td_drives_the_projected_bellman_error_towards_zero(rule):
    start = math.sqrt(pbe(MDP.initial_weights))
    for w in run(rule):
        # sqrt(PBE) falls from 8.2 to below 0.3 (seeds 0-29: 0.03-0.14 for both) while the
        # weights stay bounded; the value error does not vanish (the book's sqrt(VE) ~ 2).
        assert math.sqrt(pbe(w)) < 0.3 < start
        assert float(w.norm()) < 20.0


def test_expected_tdc_converges_in_pbe():
    w = MDP.initial_weights.clone()
    v = torch.zeros(8, dtype=torch.float64)
    for _ in range(STEPS):
        w, v = O.expected_tdc_update(
            w, v, X, MDP.target_transition, MDP.reward, MDP.gamma, MDP.mu, 0.005, 0.05
        )
    assert math.sqrt(pbe(w)) < 0.05
    ve = O.value_error(X @ w, torch.zeros(7, dtype=torch.float64), MDP.mu)
    assert 1.0 < math.sqrt(ve) < 3.0  # PBE ~ 0 is not VE ~ 0 (the book's Figure 11.5)
