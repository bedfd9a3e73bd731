"""The exact targets of a prediction learner on the NOMA joint MDP, computed once and cached.

A prediction learner (``deepnoma.agents.prediction``) estimates ``v_pi`` of a fixed target
policy from data of a behaviour policy (the target itself on-policy). This module resolves the
policies it names into joint-action probabilities (``JointPolicy``) and computes what its
estimates are measured against: the exact prediction problem (``ExactProblem``: ``v_pi``,
``P_pi``, ``r_pi``, and the state weighting ``mu`` of the data together with the distribution
of each step of a training episode), and for linear features the best approximation, the TD
fixed point and the fixed point of the learner's own update.

**Step by step.** ``StepPolicy`` is a policy as it acts, its greedy moves computed from each
state met, for scenarios whose joint MDP does not fit memory (the Monte Carlo targets of
``deepnoma.approx.monte_carlo``); ``epsilon_greedy_probability`` (the rule behind
``resolve_policy``'s tables too) and ``step_ratio`` give its probabilities and the importance
ratios at the actions taken, with the tables' bits.

**The weighting.** Training episodes have ``scenario.episode_length`` slots from the start
distribution and end by truncation; the data's states follow the behaviour policy's
per-step distributions ``d_t`` (``visits_by_step``), and ``mu`` is their mean, the episodic
on-policy distribution of Sutton & Barto 9.2 (``prediction_problem(kind="episodic")``).
Every objective is weighted by it.

**The caches.** The joint MDP of paper_2uav takes tens of seconds (the expected reward of
every joint placement), value iteration and the linear solves a few more, so each is computed
once per process and kept in the small least-recently-used cache of ``deepnoma.approx.cache``,
keyed on what it depends on: the scenario's config (as JSON), the number of user draws behind
the expected rewards, the discount, and the policies' contents (digests of their greedy
actions and their epsilon), never an object's identity. A stack of seeds (and a resumed run in
the same process) shares them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch

from deepnoma.actions import joint_index, split_joint_actions
from deepnoma.approx.cache import CACHE_SIZE, cached, clear_cache, content_digest, scenario_key
from deepnoma.approx.objectives import (
    PredictionProblem,
    best_approximation,
    episodic_emphasis,
    episodic_fixed_point,
    td_fixed_point,
    value_error,
)
from deepnoma.config.schema import ScenarioConfig
from deepnoma.errors import ConfigError
from deepnoma.oracles.markov_chain import visits_by_step
from deepnoma.oracles.policy_evaluation import (
    JointMDP,
    epsilon_greedy_policy,
    greedy_policy,
    joint_mdp,
    policy_chain,
    prediction_problem,
    uniform_policy,
)

__all__ = [
    "CACHE_SIZE",
    "ExactProblem",
    "FixedPoint",
    "JointPolicy",
    "PolicySpec",
    "StepPolicy",
    "allowed_joint_actions",
    "clear_cache",
    "exact_problem",
    "fixed_points",
    "problem_mdp",
    "resolve_policy",
    "run_exists",
    "step_policy",
    "step_ratio",
    "uniform_step_policy",
    "value_errors",
]


def problem_mdp(scenario: ScenarioConfig, n_draws: int) -> JointMDP:
    """The scenario's joint MDP, its rewards on ``n_draws`` user draws (seed 0), cached.

    Raises:
        ConfigError: For a scenario whose joint MDP is not exact (moving users, fading).
        ValueError: For one too large to hold (``MAX_EXACT_STATE_ACTIONS``).
    """
    key = content_digest(scenario_key(scenario), n_draws)
    return cached("mdp", key, lambda: joint_mdp(scenario, n_draws=n_draws, seed=0))


def allowed_joint_actions(scenario: ScenarioConfig) -> torch.Tensor:
    """``[S, A^N]`` bool: the joint actions that keep every UAV on the grid (cached).

    The joint MDP's ``allowed``, from the move tables alone (no rewards: cheap).
    """
    from deepnoma.oracles.sum_rate import as_simulator
    from deepnoma.oracles.value_iteration import joint_transitions

    def make() -> torch.Tensor:
        return joint_transitions(as_simulator(scenario))[1].cpu()

    return cached("allowed", content_digest(scenario_key(scenario)), make)


@dataclass(frozen=True)
class PolicySpec:
    """A policy as a config names it.

    Attributes:
        kind: ``"uniform"`` (every UAV uniformly among its allowed moves), ``"greedy"`` or
            ``"epsilon_greedy"`` (around the joint greedy action of ``run``'s learner, or of
            value iteration's ``Q*`` without a run) or ``"optimal"`` (greedy of ``Q*``).
        epsilon: The exploration probability of ``"epsilon_greedy"`` (else unused).
        run: A finished run folder whose learner's greedy policy the table is (or None).
        gamma: The discount of ``Q*`` (``"optimal"``, or greedy without a run).
    """

    kind: Literal["uniform", "greedy", "epsilon_greedy", "optimal"]
    epsilon: float = 0.0
    run: str | None = None
    gamma: float = 0.9

    @property
    def label(self) -> str:
        """E.g. ``"epsilon-greedy (0.1) around Q*"``."""
        if self.kind == "uniform":
            return "uniform random"
        around = f"run {self.run}" if self.run else "Q*"
        if self.kind == "epsilon_greedy":
            return f"epsilon-greedy ({self.epsilon:g}) around {around}"
        return f"greedy of {around}" if self.kind == "greedy" else "greedy of Q* (optimal)"


@dataclass(frozen=True)
class JointPolicy:
    """A resolved policy: what acts (greedy actions, epsilon) and its exact probabilities.

    Attributes:
        spec: What the config named.
        greedy: ``[S]`` int64 the greedy joint action of each joint state (the lowest allowed
            one for the uniform policy, which has none of its own).
        epsilon: The probability of a uniform joint action among the allowed ones (1 for the
            uniform policy, 0 for a greedy one).
        probabilities: ``[S, A^N]`` float64 ``pi(a | s)``: exactly what
            ``deepnoma.agents.EpsilonGreedy`` with ``greedy`` and ``epsilon`` draws.
        digest: A digest of its contents (greedy actions and epsilon): the caches' key.
    """

    spec: PolicySpec
    greedy: torch.Tensor
    epsilon: float
    probabilities: torch.Tensor
    digest: str


def _optimal_greedy(scenario: ScenarioConfig, gamma: float, n_draws: int) -> torch.Tensor:
    """The greedy joint action of value iteration's ``Q*`` on the cached joint MDP: ``[S]``."""
    from deepnoma.oracles.value_iteration import oracle_vi

    mdp = problem_mdp(scenario, n_draws)
    key = content_digest(scenario_key(scenario), n_draws, gamma)

    def make() -> torch.Tensor:
        solution = oracle_vi(scenario, gamma=gamma, reward=mdp.reward)
        return greedy_policy(mdp.allowed, solution.q).argmax(-1)

    return cached("optimal", key, make)


def resolve_policy(
    scenario: ScenarioConfig,
    spec: PolicySpec,
    n_draws: int,
    around: JointPolicy | None = None,
    run_greedy: torch.Tensor | None = None,
) -> JointPolicy:
    """The ``JointPolicy`` of ``spec`` on ``scenario`` (its greedy actions cached).

    Args:
        scenario: The scenario.
        spec: The policy.
        n_draws: User draws of the joint MDP's rewards (for ``Q*``).
        around: For a behaviour policy: explore around this policy's greedy actions instead
            of resolving ``spec``'s own table (``spec.kind`` must be ``"epsilon_greedy"``).
        run_greedy: ``[S]`` the greedy joint actions of ``spec.run``'s learner, needed when
            ``spec.run`` is set (``deepnoma.agents.finished_run.run_greedy_actions`` reads
            them: a learner is restored above this layer).

    Raises:
        ConfigError: For a ``run`` that is missing, of another scenario or of a prediction
            learner, or a scenario without an exact joint MDP.
    """
    with torch.device("cpu"):  # host-side tables, whatever the caller's default device
        return _resolve(scenario, spec, n_draws, around, run_greedy)


def _resolve(
    scenario: ScenarioConfig,
    spec: PolicySpec,
    n_draws: int,
    around: JointPolicy | None,
    run_greedy: torch.Tensor | None,
) -> JointPolicy:
    allowed = allowed_joint_actions(scenario)
    if spec.kind == "uniform":
        greedy = allowed.to(torch.int64).argmax(-1)  # the lowest allowed joint action
        epsilon = 1.0
    else:
        if around is not None:
            greedy = around.greedy
        elif spec.run is not None:
            if run_greedy is None:
                raise ValueError(f"{spec.label}: pass the run's greedy actions (run_greedy)")
            greedy = run_greedy.to(device="cpu", dtype=torch.int64)
        else:
            greedy = _optimal_greedy(scenario, spec.gamma, n_draws)
        epsilon = spec.epsilon if spec.kind == "epsilon_greedy" else 0.0
        chosen = allowed.gather(1, greedy.unsqueeze(-1)).squeeze(-1)
        if not bool(chosen.all()):
            s = int(torch.nonzero(~chosen)[0])
            raise ConfigError(
                f"the greedy policy of {spec.label} takes a joint action that leaves the grid "
                f"in joint state {s}: its learner's greedy policy must respect the action mask"
            )
    if spec.kind == "uniform":
        probabilities = uniform_policy(allowed)
    else:
        onehot = torch.nn.functional.one_hot(greedy, allowed.shape[1]).to(torch.float64)
        probabilities = epsilon_greedy_policy(allowed, onehot, epsilon)
    digest = content_digest(greedy, epsilon)
    return JointPolicy(spec, greedy, epsilon, probabilities, digest)


@dataclass(frozen=True)
class StepPolicy:
    """A policy as it acts, one step at a time, without tables over the joint states.

    Epsilon-greedy among the allowed joint actions around a greedy joint action that is
    computed from each state when it is met (``deepnoma.agents.EpsilonGreedy`` draws it so):
    what a prediction learner acts by and weights its ratios with where the joint MDP does not
    fit memory, and what the Monte Carlo targets roll out (``deepnoma.approx.monte_carlo``).
    Its probabilities are ``epsilon_greedy_probability``'s.

    Attributes:
        label: The policy in words (``PolicySpec.label``).
        epsilon: The probability of a uniform joint action among the allowed ones (1: the
            uniform policy).
        greedy: Maps ``cells [M, N]`` int64 (0-based flat cells) and their action mask
            ``[M, N, A]`` bool to the greedy moves ``[M, N]`` int64, each allowed.
        digest: A digest of what the greedy moves are a function of, and ``epsilon``: a cache
            key.
    """

    label: str
    epsilon: float
    greedy: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    digest: str


def uniform_step_policy() -> StepPolicy:
    """The uniform random policy (its greedy moves, unused, each UAV's lowest allowed one)."""

    def lowest(cells: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return mask.to(torch.int64).argmax(-1)

    return StepPolicy(PolicySpec("uniform").label, 1.0, lowest, content_digest("uniform"))


def step_policy(policy: JointPolicy, n_cells: int, n_actions: int) -> StepPolicy:
    """The ``StepPolicy`` of a resolved table policy: its greedy actions read per state."""
    table = policy.greedy

    def greedy(cells: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        joint = joint_index(cells, n_cells)
        found = table.to(cells.device).index_select(0, joint.reshape(-1))
        return split_joint_actions(found, cells.shape[-1], n_actions).view(cells.shape)

    return StepPolicy(policy.spec.label, policy.epsilon, greedy, policy.digest)


def step_ratio(target: torch.Tensor, behaviour: torch.Tensor) -> torch.Tensor:
    """Importance ratios ``pi / b`` ``[M]`` of ``epsilon_greedy_probability`` values (0: b = 0)."""
    return torch.where(behaviour > 0, target / behaviour.clamp_min(1e-300), 0.0)


@dataclass(frozen=True)
class ExactProblem:
    """The exact prediction problem of one target and behaviour policy (``exact_problem``).

    Attributes:
        problem: The objectives' ``PredictionProblem``: ``v_pi``, ``P_pi``, ``r_pi``, the
            reward of the state reached and its variance, ``gamma`` and ``mu`` (the mean of
            ``visits``).
        visits: ``[L, S]`` float64 the behaviour's state distribution at each step of a
            training episode (``L = episode_length``).
        key: Its cache key (scenario, draws, policies, discount).
    """

    problem: PredictionProblem
    visits: torch.Tensor
    key: str


def exact_problem(
    scenario: ScenarioConfig,
    target: JointPolicy,
    behaviour: JointPolicy | None,
    gamma: float,
    n_draws: int,
) -> ExactProblem:
    """``v_pi`` of ``target`` and the weighting of ``behaviour``'s data (itself when None), cached.

    Args:
        scenario: The scenario.
        target: The policy whose values are learned.
        behaviour: The policy that acts (None: the target, on-policy).
        gamma: Discount in ``[0, 1)``.
        n_draws: User draws of the joint MDP's expected rewards.
    """
    acting = target if behaviour is None else behaviour
    key = content_digest(scenario_key(scenario), n_draws, gamma, target.digest, acting.digest)

    def make() -> ExactProblem:
        mdp = problem_mdp(scenario, n_draws)
        problem = prediction_problem(
            mdp,
            target.probabilities,
            gamma,
            None if behaviour is None else behaviour.probabilities,
            kind="episodic",
        )
        transition, _ = policy_chain(mdp, acting.probabilities)
        visits = visits_by_step(transition, mdp.start, mdp.episode_length)
        return ExactProblem(problem, visits, key)

    return cached("problem", key, make)


@dataclass(frozen=True)
class FixedPoint:
    """Which fixed point a linear learner's expected update has (``fixed_points``).

    Attributes:
        kind: ``"n_step"`` (TD with windows of ``n`` steps cut at the truncation, bootstrapping
            there: TD(0), LSTD, the gradient-TD family with ``n = 1``), ``"monte_carlo"``
            (returns to the episode's end, no bootstrap) or ``"emphatic"`` (TD(0) weighted by
            the episodic emphasis).
        n: The window of ``"n_step"``.
    """

    kind: Literal["n_step", "monte_carlo", "emphatic"]
    n: int = 1

    @property
    def label(self) -> str:
        """E.g. ``"3-step TD fixed point"``."""
        if self.kind == "monte_carlo":
            return "Monte Carlo fixed point (returns to the episode's end)"
        if self.kind == "emphatic":
            return "emphatic TD fixed point"
        return "TD fixed point" if self.n == 1 else f"{self.n}-step TD fixed point"


def fixed_points(
    exact: ExactProblem, features: torch.Tensor, features_key: str, own: FixedPoint
) -> dict[str, torch.Tensor]:
    """The weights of the best approximation, the TD fixed point and ``own``'s, cached.

    Args:
        exact: The exact problem.
        features: ``[S, F]`` the feature matrix.
        features_key: What the features are a function of (the learner's feature settings
            and the grid): with ``exact.key`` the cache key.
        own: The learner's fixed point.

    Returns:
        ``{"best", "td", "own"}`` -> ``[F]`` float64 weights: ``best_approximation`` of
        ``v_pi`` under ``mu``, ``episodic_fixed_point`` with ``n = 1`` (TD(0)'s, the TD fixed
        point under ``mu``) and ``own``'s.
    """
    key = content_digest(exact.key, features_key, own.kind, own.n)

    def make() -> dict[str, torch.Tensor]:
        p, x = exact.problem, features
        args = (x, p.transition, p.reward, p.gamma)
        td = td_fixed_point(*args, p.mu)
        if own.kind == "n_step":
            mine = td if own.n == 1 else episodic_fixed_point(*args, exact.visits, own.n)
        elif own.kind == "monte_carlo":
            mine = episodic_fixed_point(*args, exact.visits, None, bootstrap_at_end=False)
        else:
            mine = td_fixed_point(*args, episodic_emphasis(p.transition, p.gamma, exact.visits))
        return {"best": best_approximation(x, p.v_pi, p.mu), "td": td, "own": mine}

    return cached("fixed_points", key, make)


def value_errors(exact: ExactProblem, features: torch.Tensor, weights: dict[str, Any]) -> dict:
    """``VE`` of each named weight vector's values ``X w`` (e.g. ``fixed_points``' result)."""
    p = exact.problem
    return {name: value_error(features @ w, p.v_pi, p.mu) for name, w in weights.items()}


def run_exists(path: str) -> bool:
    """Whether ``path`` holds a run's config (a cheap check before a run starts)."""
    from deepnoma.training.run_dir import RunDir

    return (Path(path) / RunDir.CONFIG).is_file()
