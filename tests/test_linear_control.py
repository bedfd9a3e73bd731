"""Chapters 10 and 11, control: n-step Sarsa, semi-gradient Q-learning and Greedy-GQ, linear.

* In sequential mode each learner is the textbook algorithm step for step: a plain loop over
  single env steps that applies ``deepnoma.approx.rules``' own rule (dense features, one
  transition a call) ends in the learner's weights.
* The n-step windows across batches (pending transitions, a truncation inside a window) equal
  a hand computation.
* Known answers: n-step Sarsa learns faster than one-step at an equal budget; off-policy
  Q-learning under a uniform behaviour finds value iteration's ``Q*`` where the features can
  hold it; Greedy-GQ converges to the same ``Q*``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch
from test_linear_sarsa import flat, make_batch

from deepnoma import grid
from deepnoma.actions import joint_action_mask, joint_actions
from deepnoma.agents import AGENTS, GreedyGQ, LinearQLearning, LinearSarsa, make_agent
from deepnoma.approx import rules
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.oracles.value_iteration import oracle_vi
from deepnoma.schedules import epsilon_at
from deepnoma.training.run_dir import RunDir
from deepnoma.training.trainer import RunInterrupted, Trainer, run_seeds


# ----------------------------------------------------------------------------- textbook loops
def _sequential(agent: str, frames: int, *extra: str) -> Any:
    return load_config(
        "small_2uav",
        [
            f"agent={agent}",
            f"agents.{agent}.mode=sequential",
            f"agents.{agent}.dtype=float64",
            f"agents.{agent}.alpha=0.3",
            f"agents.{agent}.epsilon.decay_frames=500",
            "train.envs=1",
            "train.steps_per_batch=10",
            f"train.total_frames={frames}",
            "train.eval_every=0",
            "train.progress=false",
            *extra,
        ],
    )


def _textbook(
    cfg: Any,
    frames: int,
    learner: Any,
    rule: Callable[[dict[str, Any]], None],
) -> None:
    """Run ``rule`` once per env step, on an env and exploration stream seeded as the trainer's.

    ``rule`` gets the step (``x``, ``joint``, ``reward``, ``x2``, ``mask2`` of ``S'``,
    ``truncated``, ``frame``) and ``choose`` (which draws the next action at ``S'``) and owns
    the dense weights; the learner's own ``w`` is only what its policy reads, copied from them.
    """
    env_seed, _ = run_seeds(cfg.seed)
    env = UavNomaEnv(cfg.scenario, batch_size=1, seed=env_seed, seeding="per_copy")
    feats, n_feat = learner.features.active, learner.features.n_features

    def dense(cells: torch.Tensor) -> torch.Tensor:
        x = torch.zeros(1, 1, n_feat, dtype=torch.float64)
        x[0, 0, feats(cells)] = 1.0
        return x

    learner.policy.epsilon = epsilon_at(cfg.agent_config.epsilon, 0)
    td = learner.policy(env.reset())  # A_0
    for frame in range(frames):
        out, td = env.step_and_maybe_reset(td)  # take A, observe R, S'
        nxt = out["next"]
        step = {
            "cells": out["agents", "info", "cell_index"][0],
            "x": dense(out["agents", "info", "cell_index"][0]),
            "joint": joint_actions(out["agents", "action"], learner.n_actions).view(1, 1),
            "reward": nxt["reward"].to(torch.float64).view(1, 1),
            "x2": dense(nxt["agents", "info", "cell_index"][0]),
            "mask2": joint_action_mask(nxt["agents", "action_mask"]).view(1, 1, -1),
            "truncated": bool(nxt["done"].item()),
            "frame": frame,
            "last": frame + 1 == frames,
        }
        rule(step)
        learner._changed()  # the policy reads the rule's weights: tell it they changed
        if not step["last"]:
            learner.policy.epsilon = epsilon_at(cfg.agent_config.epsilon, frame + 1)
            td = learner.policy(td)  # A' from S' (the first action of the next episode)


def _dense_start(learner: Any) -> torch.Tensor:
    return torch.zeros(1, learner.n_joint, learner.n_features, dtype=torch.float64)


@pytest.mark.parametrize("variant", ["discounted", "differential"])
def test_n_step_sarsa_in_sequential_mode_is_the_textbook_algorithm(tmp_path, variant):
    frames, n = 610, 3  # 30 truncations (every 20 slots), windows cut by each
    a = "agents.linear_sarsa"
    cfg = _sequential(
        "linear_sarsa", frames, f"{a}.n_steps={n}", f"{a}.variant={variant}", f"{a}.beta=0.05"
    )
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    # Sutton & Barto's n-step Sarsa boxes (10.2, 10.5) with the rules' own update, one
    # transition a call; at a truncation the window's last steps update one after another,
    # bootstrapping from the expected Sarsa value at the state the episode was cut at.
    learner = LinearSarsa(cfg.agent_config, NomaSimulator(cfg.scenario, 1), run_seeds(cfg.seed)[1])
    c, n_active = cfg.agent_config, learner.features.n_active
    state = {"w": _dense_start(learner), "avg": torch.zeros(1, dtype=torch.float64)}
    window: list[dict[str, Any]] = []

    def update(first: dict[str, Any], rewards: list[torch.Tensor], boot: torch.Tensor) -> None:
        h = len(rewards)
        r = torch.zeros(1, 1, n, dtype=torch.float64)
        r[0, 0, :h] = torch.cat(rewards).view(-1)
        nv = torch.zeros(1, 1, n, dtype=torch.float64)
        nv[0, 0, h - 1] = boot
        stops = torch.zeros(1, 1, n, dtype=torch.bool)
        stops[0, 0, h - 1] = True
        step = c.alpha / n_active
        if variant == "discounted":
            state["w"], _ = rules.n_step_sarsa(
                state["w"], first["x"], first["joint"], r, nv, c.gamma, step, stops
            )
        else:
            state["w"], state["avg"], _ = rules.differential_n_step_sarsa(
                state["w"], state["avg"], first["x"], first["joint"], r, nv, step, c.beta, stops
            )
        learner.w[0].copy_(state["w"][0].T)

    def q(x: torch.Tensor, joint: int) -> torch.Tensor:
        return rules.action_values(state["w"], x)[0, 0, joint]

    def rule(s: dict[str, Any]) -> None:
        window.append(s)
        eps = epsilon_at(c.epsilon, s["frame"])
        if len(window) > n:  # the oldest window is complete: bootstrap from q(S_t, A_t)
            x_t = window[-1]["x"]
            update(window[0], [w["reward"] for w in window[:n]], q(x_t, window[-1]["joint"]))
            window.pop(0)
        if s["truncated"]:  # the rest, oldest first, from the expected Sarsa value at S'
            while window:
                values = rules.action_values(state["w"], s["x2"])[0, 0][s["mask2"][0, 0]]
                boot = (1 - eps) * values.max() + eps * values.mean()
                update(window[0], [w["reward"] for w in window], boot)
                window.pop(0)

    _textbook(cfg, frames, learner, rule)
    assert torch.allclose(trainer.agent.w[0], state["w"][0].T, rtol=0, atol=1e-9)
    assert trainer.agent.avg_reward[0].item() == pytest.approx(state["avg"].item(), abs=1e-9)
    assert trainer.agent.updates[0] == frames - len(window)  # the rest waits, as here
    assert len(window) == n and trainer.agent.pending[0]["rows"].tolist() == [[True] * n]


@pytest.mark.parametrize("agent", ["linear_q", "greedy_gq"])
def test_off_policy_learners_in_sequential_mode_are_the_textbook_algorithms(tmp_path, agent):
    frames = 610
    cfg = _sequential(
        agent, frames, *([f"agents.{agent}.beta=0.2"] if agent == "greedy_gq" else [])
    )
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    cls = AGENTS[agent]
    learner = cls(cfg.agent_config, NomaSimulator(cfg.scenario, 1), run_seeds(cfg.seed)[1])
    c, n_active = cfg.agent_config, learner.features.n_active
    state = {"w": _dense_start(learner), "u": _dense_start(learner)}

    def rule(s: dict[str, Any]) -> None:
        # Every env step, truncated or not, bootstraps from S' (no termination).
        if agent == "linear_q":
            state["w"], _ = rules.semi_gradient_q_learning(
                state["w"],
                s["x"],
                s["joint"],
                s["reward"],
                rules.action_values(state["w"], s["x2"]),
                s["mask2"],
                c.gamma,
                c.alpha / n_active,
            )
        else:
            state["w"], state["u"], _ = rules.greedy_gq(
                state["w"],
                state["u"],
                s["x"],
                s["joint"],
                s["reward"],
                s["x2"],
                s["mask2"],
                c.gamma,
                c.alpha / n_active,
                c.beta / n_active,
            )
        learner.w[0].copy_(state["w"][0].T)

    _textbook(cfg, frames, learner, rule)
    assert torch.allclose(trainer.agent.w[0], state["w"][0].T, rtol=0, atol=1e-9)
    if agent == "greedy_gq":
        assert torch.allclose(trainer.agent.u[0], state["u"][0].T, rtol=0, atol=1e-9)
        assert bool((state["u"] != 0).any())
    assert trainer.agent.updates[0] == frames  # nothing waits for a next action


# ----------------------------------------------------------------------------- windows by hand
@pytest.mark.parametrize("variant", ["differential", "discounted"])
@pytest.mark.parametrize("batch_step", ["repeat_aware", "sum"])
def test_n_step_windows_across_batches_equal_a_hand_computation(variant, batch_step):
    a = "agents.linear_sarsa"
    cfg = load_config(
        "small_2uav",
        [
            "agent=linear_sarsa",
            f"{a}.n_steps=2",
            f"{a}.variant={variant}",
            f"{a}.batch_step={batch_step}",
            f"{a}.alpha=0.4",
            f"{a}.beta=0.3",
            f"{a}.gamma=0.8",
            f"{a}.dtype=float64",
        ],
    )
    agent = make_agent(cfg, NomaSimulator(cfg.scenario, 1), seed=0)
    agent.w[0].uniform_(-5, 5, generator=torch.Generator().manual_seed(1))
    agent.avg_reward[0].fill_(30.0)
    agent.policy.epsilon = 0.2
    w0, rbar0, g = agent.w[0].clone(), 30.0, 0.8
    L, U, R, D = grid.LEFT, grid.UP, grid.RIGHT, grid.DOWN
    # Batch 1: slot 0 -> slot 1 (truncated after it) -> slot 2 (a new episode).
    cells = [[(2, 2), (4, 2)], [(3, 2), (5, 2)], [(3, 1), (6, 1)]]
    nxt = [[(3, 2), (5, 2)], [(4, 2), (6, 2)], [(4, 1), (5, 1)]]
    moves = [[R, R], [R, R], [R, L]]
    rewards = [40.0, 25.0, 35.0]
    agent.update(make_batch(cells, moves, rewards, nxt, [False, True, False]))

    def feats(c):  # as in test_linear_sarsa: cells, pair offset, regions, bias
        (x1, y1), (x2, y2) = c
        dx, dy = max(-2, min(2, x2 - x1)), max(-2, min(2, y2 - y1))
        regions = 61 + ((x1 - 1) // 5) * 2 + (x2 - 1) // 5
        return [flat(x1, y1, 3), 18 + flat(x2, y2, 3), 36 + (dx + 2) * 5 + (dy + 2), regions, 65]

    def q(w, c, joint):
        return sum(w[k, joint].item() for k in feats(c))

    def expected(w, c, allowed):  # expected Sarsa at the cut state, epsilon 0.2
        values = [q(w, c, j) for j in range(16) if allowed[j]]
        return 0.8 * max(values) + 0.2 * sum(values) / len(values)

    def apply(w, steps):  # one synchronous step: [(cells, joint, delta)], step alpha / 5
        out, touched = w.clone(), {}
        for c, joint, d in steps:
            for k in feats(c):
                touched.setdefault((k, joint), []).append(d / 5)
        for key, v in touched.items():
            if batch_step == "sum" or len(v) == 1:
                out[key] += 0.4 * sum(v)
            else:
                out[key] += (1 - 0.6 ** len(v)) * sum(v) / len(v)
        return out

    def avg_step(rbar, deltas, lengths):
        if batch_step == "sum":
            return rbar + 0.3 * sum(deltas)
        h = sum(lengths) / len(lengths)
        return rbar + (1 - (1 - 0.3 * h) ** len(deltas)) * sum(
            d / k for d, k in zip(deltas, lengths, strict=True)
        ) / len(deltas)

    rr, rl, ul, dl = R * 4 + R, R * 4 + L, U * 4 + L, D * 4 + L
    cut = expected(w0, nxt[1], [j % 4 != R for j in range(16)])  # UAV 1 at (6, 2): no right
    # Slot 0's window is cut after two steps, slot 1's after one; slot 2 waits.
    if variant == "differential":
        d = [40 - rbar0 + 25 - rbar0 + cut - q(w0, cells[0], rr), 25 - rbar0 + cut]
        d[1] -= q(w0, cells[1], rr)
        rbar1 = avg_step(rbar0, d, [2, 1])
    else:
        d = [40 + g * 25 + g * g * cut - q(w0, cells[0], rr), 25 + g * cut - q(w0, cells[1], rr)]
        rbar1 = rbar0
    w1 = apply(w0, [(cells[0], rr, d[0]), (cells[1], rr, d[1])])
    assert torch.allclose(agent.w[0], w1, rtol=0, atol=1e-12)
    assert agent.avg_reward[0].item() == pytest.approx(rbar1, abs=1e-12)
    p = agent.pending[0]
    assert p is not None and p["rows"].tolist() == [[False, True]]  # [B, n]: slot 2 only
    # Batch 2: slots 3 and 4. Slot 2's window (slots 2, 3) completes with slot 4's action;
    # slots 3 and 4 wait for the next batch.
    cells2 = [nxt[2], [(4, 2), (4, 1)]]
    nxt2 = [[(4, 2), (4, 1)], [(4, 1), (3, 1)]]
    agent.update(make_batch(cells2, [[U, L], [D, L]], [10.0, 20.0], nxt2, [False, False]))
    if variant == "differential":
        d2 = 35 - rbar1 + 10 - rbar1 + q(w1, cells2[1], dl) - q(w1, cells[2], rl)
        rbar2 = avg_step(rbar1, [d2], [2])
    else:
        d2 = 35 + g * 10 + g * g * q(w1, cells2[1], dl) - q(w1, cells[2], rl)
        rbar2 = rbar1
    assert torch.allclose(agent.w[0], apply(w1, [(cells[2], rl, d2)]), rtol=0, atol=1e-12)
    assert agent.avg_reward[0].item() == pytest.approx(rbar2, abs=1e-12)
    assert agent.updates[0] == 3
    p = agent.pending[0]
    assert p["rows"].tolist() == [[True, True]]
    assert p["action"].tolist() == [[ul, dl]] and p["reward"].tolist() == [[10.0, 20.0]]
    # The window state is a member's own, and survives a round trip through state_dict.
    again = make_agent(cfg, NomaSimulator(cfg.scenario, 1), seed=0)
    again.load_state_dict(agent.state_dict())
    assert all(torch.equal(again.pending[0][k], v) for k, v in p.items())


# ----------------------------------------------------------------------------- known answers
def _tiny_run(tmp_path, preset: str, agent: str, seed: int, frames: int, *extra: str):
    cfg = load_config(
        preset,
        [
            f"agent={agent}",
            f"seed={seed}",
            "train.envs=64",
            "train.steps_per_batch=20",
            f"train.total_frames={frames}",
            "train.progress=false",
            "train.eval_every=0",
            "train.checkpoint_every=1000",
            "eval.draws=16",
            *extra,
        ],
    )
    trainer = Trainer(cfg, tmp_path / "_".join([agent, str(seed), str(frames), *extra]))
    trainer.run()
    return trainer.agent


@pytest.fixture(scope="module")
def tiny_2uav_low_vi() -> Any:
    return oracle_vi(load_config("tiny_2uav_low").scenario, gamma=0.9, n_draws=16)


@pytest.mark.parametrize(
    "seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)]
)
def test_n_step_sarsa_learns_faster_than_one_step_at_an_equal_budget(
    tmp_path, seed, tiny_2uav_low_vi
):
    """Sutton & Barto 10.2 (Figure 10.4): an intermediate n learns faster than n = 1.

    Discounted Sarsa on tiny_2uav_low from zero weights, 40k env steps: its values must grow
    to about 540, and the n-step return carries each reward n slots back per update. The
    greedy policy's value lost against V* (over every joint state) is measured exactly.
    Measured on seeds 0-2: 23.9, 26.8, 20.9 for n = 1 against 12.4, 10.2, 14.1 for n = 4.
    (The differential variant, whose values need not grow, gains nothing from n here:
    docs/approximation.md.)
    """
    a = "agents.linear_sarsa"
    common = ("linear_sarsa", seed, 40_000, f"{a}.variant=discounted")
    loss = {}
    for n in (1, 4):
        agent = _tiny_run(
            tmp_path,
            "tiny_2uav_low",
            *common,
            f"{a}.n_steps={n}",
            f"{a}.epsilon.decay_frames=20000",
        )
        loss[n] = tiny_2uav_low_vi.compare_to_optimal(agent.joint_q())["mean_value_loss"]
    assert loss[4] < 0.75 * loss[1], loss


@pytest.fixture(scope="module")
def tiny_1uav_vi() -> Any:
    return oracle_vi(load_config("tiny_1uav").scenario, gamma=0.9, n_draws=16)


def _q_error(agent: Any, vi: Any) -> float:
    allowed = torch.isfinite(vi.q)
    return float((agent.joint_q() - vi.q)[allowed].abs().max())


def test_off_policy_q_learning_finds_q_star_where_the_features_hold_it(tmp_path, tiny_1uav_vi):
    """Under a uniform behaviour (epsilon = 1: fully off-policy) with one UAV's cell one-hot
    (a table per joint action, plus a bias), semi-gradient Q-learning's fixed point is Q*: the
    learner ends within 1e-4 of value iteration's Q* on every allowed entry (from about 209)."""
    a = "agents.linear_q"
    agent = _tiny_run(
        tmp_path,
        "tiny_1uav",
        "linear_q",
        0,
        256_000,
        f"{a}.epsilon.end=1.0",
        f"{a}.dtype=float64",
    )
    assert isinstance(agent, LinearQLearning)
    assert float(tiny_1uav_vi.q[torch.isfinite(tiny_1uav_vi.q)].min()) > 200
    assert _q_error(agent, tiny_1uav_vi) < 1e-4


def test_greedy_gq_converges_to_q_star_on_a_tiny_problem(tmp_path, tiny_1uav_vi):
    """Greedy-GQ under the same uniform behaviour: its secondary weights estimate the expected
    TD error, zero at Q* (which the features hold), so it converges to Q* as Q-learning does,
    more slowly (the gradient correction pulls along the greedy next state's features)."""
    a = "agents.greedy_gq"
    agent = _tiny_run(
        tmp_path,
        "tiny_1uav",
        "greedy_gq",
        0,
        384_000,
        f"{a}.epsilon.end=1.0",
        f"{a}.dtype=float64",
    )
    assert isinstance(agent, GreedyGQ) and bool((agent.u != 0).any())
    assert _q_error(agent, tiny_1uav_vi) < 0.1  # from about 209 at the start


# ----------------------------------------------------------------------------- resume
@pytest.mark.parametrize("agent", ["linear_sarsa", "greedy_gq"])
def test_a_sequential_run_resumes_exactly(tmp_path, agent):
    """The torch sequential loop (counter streams): a run killed mid-window resumes bit for bit.

    With ``n_steps=3`` and 7 slots a batch, every checkpoint holds a partial window.
    """
    extra = ["agents.linear_sarsa.n_steps=3"] if agent == "linear_sarsa" else []
    cfg = _sequential(agent, 700, "train.steps_per_batch=7", "train.checkpoint_every=4", *extra)
    full = Trainer(cfg, tmp_path / "full").run()
    with pytest.raises(RunInterrupted):
        Trainer(cfg, tmp_path / "cut").run(stop_after=9)  # last checkpoint: batch 8
    resumed = Trainer(cfg, tmp_path / "cut").run(resume=True)
    x = torch.load(RunDir(tmp_path / "full").checkpoints()[0], weights_only=False)["agent"]
    y = torch.load(RunDir(tmp_path / "cut").checkpoints()[0], weights_only=False)["agent"]
    assert x.keys() == y.keys()
    for key in x:
        if isinstance(x[key], torch.Tensor):
            assert torch.equal(x[key], y[key]), key
        elif isinstance(x[key], dict):
            assert all(torch.equal(x[key][k], y[key][k]) for k in x[key]), key
        else:
            assert x[key] == y[key], key
    for key in ("env_steps", "test_steady_sum_rate", "test_final_cells", "episodes"):
        assert full[key] == resumed[key]
