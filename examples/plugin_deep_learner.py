"""A plugin deep learner: independent DQN with a network of its own for every UAV.

    DEEPNOMA_PLUGINS=examples/plugin_deep_learner.py python train.py config=tiny_2uav agent=idqn_own

``idqn`` shares one network among the UAVs (an id in each UAV's observation tells them apart);
this one gives every UAV its own weights. A deep learner is its ``_build``: the value networks,
the loss built around them, the exploration and the keys to store
(``deepnoma.agents.deep_common.DeepQParts``). Replay, n-step returns, reward normalization,
Adam, target networks, checkpoints and, with ``train.seeds=K train.fuse_networks=true``, its
K seeds as one vmapped ensemble come with ``DeepQLearner``.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from pydantic import BaseModel
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import MultiAgentMLP

from deepnoma.agents import register_agent
from deepnoma.agents.deep_common import ACTIVATIONS, DeepQParts, agent_greedy
from deepnoma.agents.idqn import IDQN
from deepnoma.config.schema import IdqnConfig, ScenarioConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator


class IdqnOwnConfig(IdqnConfig):
    """``agents.idqn_own``: ``idqn``'s keys."""


class IdqnOwn(IDQN):
    """Independent DQN without parameter sharing, registered as ``idqn_own``."""

    name: ClassVar[str] = "idqn_own"
    label: ClassVar[str] = "Independent DQN, a network per UAV"
    config_class: ClassVar[type[BaseModel]] = IdqnOwnConfig

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Refuse a demand map: this network reads the UAVs' observations only."""
        if scenario.observation.demand == "none":
            return []
        return [f"agent={cls.name} reads no demand map: set scenario.observation.demand=none"]

    def _build(self, sim: NomaSimulator) -> DeepQParts:
        parts = super()._build(sim)  # idqn's loss, exploration and keys
        net = MultiAgentMLP(
            n_agent_inputs=sim.observation_dim,
            n_agent_outputs=sim.n_actions,
            n_agents=sim.n_uavs,
            centralized=False,
            share_params=False,  # the one change: a weight set per UAV
            num_cells=list(self.cfg.hidden),
            activation_class=ACTIVATIONS[self.cfg.activation],
            device=sim.device,
        )
        qnet = TensorDictSequential(
            TensorDictModule(
                net, in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")]
            ),
            agent_greedy(),
        )
        return dataclasses.replace(parts, networks=(qnet,))


register_agent(IdqnOwn)
