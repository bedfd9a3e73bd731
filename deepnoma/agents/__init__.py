"""Learners, by name: the registry ``train.py`` and ``evaluate.py`` build them from."""

from __future__ import annotations

from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.central_q import CentralQ
from deepnoma.agents.decentral_q import DecentralQ, IndependentQ, JointVisitCounter
from deepnoma.agents.deep_common import DeepQLearner
from deepnoma.agents.dqn import DQN
from deepnoma.agents.idqn import IDQN
from deepnoma.agents.linear_sarsa import LinearSarsa
from deepnoma.agents.qmix import QMIX
from deepnoma.agents.vdn import VDN
from deepnoma.config.schema import AGENT_NAMES, Config
from deepnoma.envs.simulator import NomaSimulator

__all__ = [
    "AGENTS",
    "DQN",
    "IDQN",
    "QMIX",
    "VDN",
    "Agent",
    "CentralQ",
    "DecentralQ",
    "DeepQLearner",
    "EpsilonGreedy",
    "GreedyPolicy",
    "IndependentQ",
    "JointVisitCounter",
    "LinearSarsa",
    "make_agent",
]

AGENTS: dict[str, type[Agent]] = {
    cls.name: cls for cls in (CentralQ, DecentralQ, IndependentQ, LinearSarsa, DQN, IDQN, VDN, QMIX)
}

if set(AGENTS) != set(AGENT_NAMES):  # a learner without a config section, or the reverse
    raise ImportError(f"agent registry {sorted(AGENTS)} != config sections {sorted(AGENT_NAMES)}")


def make_agent(cfg: Config, sim: NomaSimulator, seed: int) -> Agent:
    """Build the learner ``cfg.agent`` with its hyper-parameters for ``sim``."""
    return AGENTS[cfg.agent](cfg.agent_config, sim, seed)
