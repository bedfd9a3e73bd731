"""Off-policy prediction learners (Sutton & Barto, chapter 11).

They learn ``v_pi`` of a target policy (by default the optimal one, greedy of value
iteration's ``Q*``) from the data of a behaviour policy (by default epsilon-greedy around the
target's greedy action, ``behaviour_epsilon = 0.5``), correcting for the difference with the
importance ratios ``rho = pi(A | S) / b(A | S)``, exact from the two policies' probabilities.
Everything else (features, acting, slot-by-slot updates, the exact objectives, bootstrapping
through a truncation) is ``deepnoma.agents.prediction``'s; the objectives weight the states by
the behaviour's episodic distribution ``mu``, the distribution the data follow.

* ``OffPolicyTD``: semi-gradient off-policy TD(0) (11.1, eq. 11.2). The deadly triad: with
  function approximation it may diverge (Baird's counterexample, ``deepnoma.envs.baird``);
  where it converges, it is to the TD fixed point under ``mu``.
* ``OffPolicyNStepTD``: n-step semi-gradient TD with per-decision importance sampling and
  control variates (eq. 7.13, the state-value form of 11.6).
* ``GTD2`` and ``TDC``: the gradient-TD learners of 11.7, linear, with secondary weights;
  they converge to where the projected Bellman error is zero (the TD fixed point under
  ``mu``) for any behaviour policy.
* ``EmphaticTD``: emphatic TD(0) (11.8), whose follow-on trace restarts with each episode;
  it converges to the TD fixed point weighted by the episodic emphasis.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
from pydantic import BaseModel

from deepnoma.agents.prediction import F64, PredictionLearner, WindowedPrediction
from deepnoma.approx import rules
from deepnoma.approx.cache import content_digest
from deepnoma.approx.targets import (
    FixedPoint,
    JointPolicy,
    PolicySpec,
    StepPolicy,
    resolve_policy,
    uniform_step_policy,
)
from deepnoma.config.schema import (
    GradientTDConfig,
    OffPolicyConfig,
    OffPolicyNStepConfig,
)
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["GTD2", "TDC", "EmphaticTD", "OffPolicyNStepTD", "OffPolicyTD"]


class _OffPolicy(PredictionLearner):
    """Acts by the behaviour policy of ``OffPolicyConfig`` (see the module docstring)."""

    off_policy: ClassVar[bool] = True

    def _behaviour(self, target: JointPolicy) -> JointPolicy | None:
        c = self.cfg
        assert isinstance(c, OffPolicyConfig)
        if c.behaviour == "uniform":
            spec = PolicySpec("uniform")
            return resolve_policy(self.scenario, spec, c.oracle_draws)
        spec = PolicySpec("epsilon_greedy", c.behaviour_epsilon, c.target_run, c.gamma)
        return resolve_policy(self.scenario, spec, c.oracle_draws, around=target)

    def _behaviour_step(self, target: StepPolicy) -> StepPolicy | None:
        """The behaviour as a ``StepPolicy``: uniform, or epsilon-greedy around the target's."""
        c = self.cfg
        assert isinstance(c, OffPolicyConfig)
        if c.behaviour == "uniform":
            return uniform_step_policy()
        spec = PolicySpec("epsilon_greedy", c.behaviour_epsilon, c.target_run, c.gamma)
        digest = content_digest(target.digest, c.behaviour_epsilon)
        return StepPolicy(spec.label, c.behaviour_epsilon, target.greedy, digest)


class OffPolicyTD(_OffPolicy):
    """Semi-gradient off-policy TD(0) (Sutton & Barto 11.1, ``rules.off_policy_td``).

    ``w += alpha rho_t delta_t grad v_hat(S_t)`` on every slot, bootstrapping through a
    truncation. May diverge with function approximation (11.3); where it converges it is to
    the TD fixed point under the behaviour's ``mu``.
    """

    name: ClassVar[str] = "off_policy_td"
    label: ClassVar[str] = "Off-policy TD(0)"
    config_class: ClassVar[type[BaseModel]] = OffPolicyConfig

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        alpha = self.step
        errors = []
        for t in range(len(ends)):
            d = self._slot(data, t)
            value, x = self._value_and_gradient(self.w, d["cells"])
            nv = self._values(self.w, d["next_cells"])
            self.w, delta = rules.off_policy_td(
                self.w, x, d["reward"], nv, d["rho"], self.gamma, alpha, d["cont"], value
            )
            errors.append(delta)
        return errors


class OffPolicyNStepTD(_OffPolicy, WindowedPrediction):
    """n-step off-policy TD with per-decision importance sampling (``rules.off_policy_n_step_td``).

    ``w += alpha (G - v_hat(S_t)) grad v_hat(S_t)`` with the per-decision return of eq. 7.13
    (each ratio weighting its own step, the control variate ``v_hat`` where the target would
    not have acted so); windows cut at the truncation bootstrap there. Its expected return is
    the target's, so where it converges it is to the n-step fixed point of the target's chain
    under the behaviour's step distributions (``objectives.episodic_fixed_point``).
    """

    name: ClassVar[str] = "off_policy_n_step_td"
    label: ClassVar[str] = "Off-policy n-step TD (per-decision)"
    config_class: ClassVar[type[BaseModel]] = OffPolicyNStepConfig

    def _window_rule(
        self,
        cells: torch.Tensor,
        rewards: torch.Tensor,
        next_values: torch.Tensor,
        stops: torch.Tensor,
        rho: torch.Tensor | None,
    ) -> torch.Tensor:
        assert rho is not None
        value, x = self._value_and_gradient(self.w, cells)
        alpha = self.step
        self.w, error = rules.off_policy_n_step_td(
            self.w, x, rewards, next_values, rho, self.gamma, alpha, stops, value
        )
        return error


class _GradientTD(_OffPolicy):
    """GTD2 and TDC: linear, with secondary weights ``v [K, F]`` (part of each member's state)."""

    linear_only: ClassVar[bool] = True
    config_class: ClassVar[type[BaseModel]] = GradientTDConfig
    _rule: ClassVar[Any]

    def __init__(self, cfg: GradientTDConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        super().__init__(cfg, sim, seeds)
        self.v = torch.zeros_like(self.w)

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        c = self.cfg
        assert isinstance(c, GradientTDConfig)
        alpha, beta = self.step, c.beta * self.decay * self.scale
        rule = type(self)._rule
        errors = []
        for t in range(len(ends)):
            d = self._slot(data, t)
            x, next_x = self._x(d["cells"]), self._x(d["next_cells"])
            self.w, self.v, delta = rule(
                self.w, self.v, x, d["reward"], next_x, self.gamma, alpha, beta, d["rho"], d["cont"]
            )
            errors.append(delta)
        return errors

    def _extra_state(self, member: int) -> dict[str, Any]:
        return {"v": self.v[member].clone()}

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        self.v[member].copy_(state["v"])

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w``, ``values`` and the secondary weights ``v`` ``[F]``."""
        return {**super().tables(member), "v": self.v[member].clone()}


class GTD2(_GradientTD):
    """GTD2 (Sutton & Barto 11.7, ``rules.gtd2``): ``w += alpha rho (x - gamma x') x^T v``.

    ``v += beta rho (delta - v^T x) x`` tracks the least-squares fit of the TD error; ``w``
    descends the projected Bellman error, towards the TD fixed point under ``mu``.
    """

    name: ClassVar[str] = "gtd2"
    label: ClassVar[str] = "GTD2"
    _rule = staticmethod(rules.gtd2)


class TDC(_GradientTD):
    """TDC, or GTD(0) (Sutton & Barto 11.7, ``rules.tdc``).

    ``w += alpha rho (delta x - gamma x' (x^T v))``, ``v`` as GTD2's: the TD(0) update with a
    gradient correction; converges to the TD fixed point under ``mu``.
    """

    name: ClassVar[str] = "tdc"
    label: ClassVar[str] = "TDC"
    _rule = staticmethod(rules.tdc)


class EmphaticTD(_OffPolicy):
    """Emphatic TD(0) (Sutton & Barto 11.8, ``rules.emphatic_td``), interest 1 everywhere.

    ``w += alpha M_t rho_t delta_t grad v_hat(S_t)`` with the emphasis ``M_t = gamma
    rho_{t-1} M_{t-1} + 1``, whose follow-on carry ``rho_{t-1} M_{t-1}`` (``[B]`` per member,
    part of its state) restarts at 0 with each episode. Linear, it converges to the TD fixed
    point weighted by the episodic emphasis (``objectives.episodic_emphasis``).
    """

    name: ClassVar[str] = "emphatic_td"
    label: ClassVar[str] = "Emphatic TD(0)"
    config_class: ClassVar[type[BaseModel]] = OffPolicyConfig

    def __init__(self, cfg: OffPolicyConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        super().__init__(cfg, sim, seeds)
        self.follow_on: list[torch.Tensor | None] = [None] * self.n_members

    @classmethod
    def fixed_point(cls, cfg: BaseModel) -> FixedPoint:
        """The TD fixed point weighted by the episodic emphasis."""
        return FixedPoint("emphatic")

    def _learn(self, data: dict[str, Any], ends: list[bool]) -> list[torch.Tensor]:
        alpha = self.step
        k, b = data["reward"].shape[:2]
        carry = torch.stack(
            [
                torch.zeros(b, dtype=F64, device=self.device) if f is None else f
                for f in self.follow_on
            ]
        )
        errors = []
        for t, end in enumerate(ends):
            d = self._slot(data, t)
            value, x = self._value_and_gradient(self.w, d["cells"])
            nv = self._values(self.w, d["next_cells"])
            self.w, delta, carry = rules.emphatic_td(
                self.w,
                x,
                d["reward"],
                nv,
                d["rho"],
                carry,
                self.gamma,
                alpha,
                continues=d["cont"],
                value=value,
            )
            if end:
                carry = torch.zeros_like(carry)
            errors.append(delta)
        self.follow_on = [carry[i].clone() for i in range(k)]
        return errors

    def _extra_state(self, member: int) -> dict[str, Any]:
        f = self.follow_on[member]
        return {"follow_on": None if f is None else f.clone()}

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        f = state["follow_on"]
        self.follow_on[member] = None if f is None else f.to(self.device).clone()
