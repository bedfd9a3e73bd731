"""Independent DQN per UAV with shared parameters (decentralized, the paper's section III).

Each UAV ``i`` learns ``Q(o_i, a_i)`` from its own observation (own position, all positions,
one-hot id, so one set of weights serves every UAV), on its eq. (20) reward or on the eq. (7)
team reward, treating the other UAVs as part of the environment. This is the function
approximation counterpart of ``independent_q``.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import DQNLoss, LossModule

from deepnoma.agents.deep_common import (
    AGENT_OBS_KEYS,
    DONE_KEYS,
    DeepQLearner,
    DeepQParts,
    agent_q_network,
    next_keys,
    with_demand,
)
from deepnoma.config.schema import IdqnConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["IDQN"]


class IDQN(DeepQLearner):
    """Independent deep Q-learning with parameter sharing.

    Tan, "Multi-agent reinforcement learning: independent vs. cooperative agents", ICML 1993
    (independent Q-learning); Tampuu et al., "Multiagent cooperation and competition with deep
    reinforcement learning", PLoS ONE 2017 (independent DQN); parameter sharing with an agent
    id: Gupta et al., AAMAS 2017 workshops; Sutton & Barto (2018), ch. 9-11.

    ``DQNLoss`` runs on per-agent keys: ``("agents", "action_value")`` ``[M, N, A]``,
    ``("agents", "action")`` ``[M, N]``, ``("agents", "chosen_action_value")`` ``[M, N, 1]``,
    the reward ``("next", "agents", "reward")`` ``[M, N, 1]`` and the per-agent done flags
    ``("next", "agents", "done" | "terminated")`` ``[M, N, 1]`` expanded from the root ones.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator (sizes, device).
        seed: The learner's seed (initialization, exploration and replay sampling).
    """

    name: ClassVar[str] = "idqn"
    label: ClassVar[str] = "Independent DQN"
    config_class: ClassVar[type[BaseModel]] = IdqnConfig
    cfg: IdqnConfig

    def _build(self, sim: NomaSimulator) -> DeepQParts:
        cfg = self.cfg

        def make_loss(qnet: TensorDictModuleBase) -> DQNLoss:
            loss = DQNLoss(
                qnet,
                loss_function=cfg.loss,
                delay_value=True,
                double_dqn=cfg.double_dqn,
                action_space="categorical",
            )
            loss.set_keys(
                action=("agents", "action"),
                action_value=("agents", "action_value"),
                value=("agents", "chosen_action_value"),
                reward=("agents", "reward"),
                done=("agents", "done"),
                terminated=("agents", "terminated"),
            )
            return loss

        reward_key = ("agents", "reward") if cfg.reward == "per_uav" else "reward"
        reward_next = next_keys([reward_key])[0]
        obs = with_demand(list(AGENT_OBS_KEYS), sim)
        return DeepQParts(
            networks=(agent_q_network(cfg, sim),),
            make_loss=make_loss,
            explore=self.egreedy(("agents", "action"), ("agents", "action_mask")),
            decode=(),
            keys=[*obs, ("agents", "action"), *next_keys(obs), reward_next, *DONE_KEYS],
            reward_key=reward_key,
        )

    def _configure_loss(self, loss: LossModule) -> None:
        # n-step sums carry their own discount exponent; per agent, like the reward.
        loss.value_estimator.set_keys(steps_to_next_obs=("agents", "steps_to_next_obs"))

    def _loss_input(self, sample: TensorDictBase) -> TensorDictBase:
        """Normalize the reward, then give every agent its reward, done flags and n-step m."""
        sample = super()._loss_input(sample)
        m, n = sample.batch_size[0], self.n_uavs
        nxt = sample.get("next")
        if self.cfg.reward == "team":
            nxt.set(("agents", "reward"), nxt.get("reward").unsqueeze(-2).expand(m, n, 1))
        for key in ("done", "terminated"):
            nxt.set(("agents", key), nxt.get(key).unsqueeze(-2).expand(m, n, 1))
        steps = sample.get("steps_to_next_obs", None)
        if steps is not None:
            sample.set(("agents", "steps_to_next_obs"), steps.reshape(m, 1, 1).expand(m, n, 1))
        return sample
