"""Centralized DQN over the joint action: the paper's section II with function approximation.

One network maps the global state (all UAV positions, ``"state"`` ``[B, 2N]``) to the ``A^N``
joint action values of eq. (4), trained on the team reward (eq. 7). The joint action mask (the
product of the per-UAV masks) is computed inside the value network, so the greedy choice, the
TD target's max over ``("next", ...)`` and the exploration draw all stay among possible moves.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from pydantic import BaseModel
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import MLP, QValueModule
from torchrl.modules.models import DuelingMlpDQNet
from torchrl.objectives import DQNLoss

from deepnoma.actions import (
    joint_action_mask,
    split_joint_actions,
)
from deepnoma.agents.deep_common import (
    ACTIVATIONS,
    DONE_KEYS,
    DeepQLearner,
    DeepQParts,
    concat_module,
    demand_encoder,
    next_keys,
    with_demand,
)
from deepnoma.config.schema import DqnConfig, ScenarioConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["DQN", "JointActionDecoder", "JointActionMask"]


class JointActionMask(nn.Module):
    """Allowed joint actions ``[..., A^N]`` from per-UAV masks ``[..., N, A]``.

    The encoding is ``deepnoma.actions.joint_actions`` (UAV 0 most significant),
    the one the tabular learners and ``oracle_vi`` use.
    """

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        """``[..., N, A]`` bool to ``[..., A^N]`` bool."""
        return joint_action_mask(mask)


class JointActionDecoder(nn.Module):
    """Per-UAV actions ``[..., N]`` of joint action indices ``[...]``.

    Args:
        n_uavs: N.
        n_actions: A.
    """

    def __init__(self, n_uavs: int, n_actions: int) -> None:
        super().__init__()
        self.n_uavs, self.n_actions = n_uavs, n_actions

    def forward(self, joint: torch.Tensor) -> torch.Tensor:
        """``[...]`` int64 to ``[..., N]`` int64."""
        return split_joint_actions(joint, self.n_uavs, self.n_actions)


class DQN(DeepQLearner):
    """Centralized deep Q-network over joint actions.

    Mnih et al., "Human-level control through deep reinforcement learning", Nature 2015;
    double DQN: van Hasselt et al., AAAI 2016; dueling heads: Wang et al., ICML 2016; n-step
    returns: Sutton & Barto (2018), ch. 7, with function approximation as in ch. 9-11, the route
    the paper's section II-C points to for larger N.

    Keys: reads ``"state"`` ``[B, 2N]`` and ``("agents", "action_mask")`` ``[B, N, A]``; writes
    ``"joint_action_mask"`` ``[B, A^N]``, ``"joint_action_value"`` ``[B, A^N]``,
    ``"joint_action"`` ``[B]`` and ``("agents", "action")`` ``[B, N]``.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator (sizes, device).
        seed: The learner's seed (initialization, exploration and replay sampling).
    """

    name: ClassVar[str] = "dqn"
    label: ClassVar[str] = "Joint-action DQN"
    config_class: ClassVar[type[BaseModel]] = DqnConfig
    max_joint_actions: ClassVar[int] = 4**4
    """Most joint-action outputs ``A^N`` it accepts (N <= 4 with four moves)."""
    cfg: DqnConfig

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Refuse more than ``max_joint_actions`` joint-action outputs."""
        a, n = scenario.n_actions, scenario.n_uavs
        if a**n <= cls.max_joint_actions:
            return []
        return [
            f"agent={cls.name} needs {a}^{n} = {a**n} joint-action outputs, above "
            f"{cls.max_joint_actions} (N <= 4): use agent=idqn, vdn or qmix"
        ]

    def _build(self, sim: NomaSimulator) -> DeepQParts:
        cfg, dev = self.cfg, self.device
        n, a = sim.n_uavs, sim.n_actions
        n_joint = a**n
        spec = Categorical(n_joint, device=dev)
        act = ACTIVATIONS[cfg.activation]
        # With a demand map, its features are appended to the state the network reads.
        encoder = demand_encoder(cfg, sim)
        inputs: list[TensorDictModule] = []
        state_key, width = "state", 2 * n
        if encoder is not None:
            inputs = [encoder, concat_module(["state", "demand_features"], "state_features")]
            state_key, width = "state_features", 2 * n + cfg.encoder_features
        if cfg.dueling:
            net: nn.Module = DuelingMlpDQNet(
                n_joint,
                mlp_kwargs_feature={
                    "in_features": width,
                    "num_cells": list(cfg.hidden[:-1]),
                    "out_features": cfg.hidden[-1],
                    "activation_class": act,
                    "activate_last_layer": True,
                },
                mlp_kwargs_output={
                    "in_features": cfg.hidden[-1],
                    "num_cells": [cfg.hidden[-1]],
                    "activation_class": act,
                },
                device=dev,
            )
        else:
            net = MLP(
                in_features=width,
                out_features=n_joint,
                num_cells=list(cfg.hidden),
                activation_class=act,
                device=dev,
            )
        value_net = TensorDictSequential(
            # Inside the value net: DQNLoss reruns it on ("next", ...), so the target's max is
            # the masked max too.
            TensorDictModule(
                JointActionMask(),
                in_keys=[("agents", "action_mask")],
                out_keys=["joint_action_mask"],
            ),
            *inputs,
            TensorDictModule(net, in_keys=[state_key], out_keys=["joint_action_value"]),
            QValueModule(
                action_value_key="joint_action_value",
                action_mask_key="joint_action_mask",
                out_keys=["joint_action", "joint_action_value", "joint_chosen_action_value"],
                spec=spec,
            ),
        )
        decode = TensorDictModule(
            JointActionDecoder(n, a), in_keys=["joint_action"], out_keys=[("agents", "action")]
        )
        double_dqn, loss_function = cfg.double_dqn, cfg.loss

        def make_loss(value_net: TensorDictModuleBase) -> DQNLoss:
            loss = DQNLoss(
                value_net,
                loss_function=loss_function,
                delay_value=True,
                double_dqn=double_dqn,
                action_space=spec,
            )
            loss.set_keys(
                action="joint_action",
                action_value="joint_action_value",
                value="joint_chosen_action_value",
                reward="reward",
                done="done",
                terminated="terminated",
            )
            return loss

        obs = with_demand(["state", ("agents", "action_mask")], sim)
        return DeepQParts(
            networks=(value_net,),
            make_loss=make_loss,
            explore=self.egreedy("joint_action", "joint_action_mask"),
            decode=(decode,),
            keys=[*obs, "joint_action", *next_keys(obs), ("next", "reward"), *DONE_KEYS],
            reward_key="reward",
        )
