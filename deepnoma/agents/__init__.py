"""Learners, by name: the registry ``train.py`` and ``evaluate.py`` build them from."""

from __future__ import annotations

from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.central_q import CentralQ
from deepnoma.agents.decentral_q import DecentralQ, IndependentQ, JointVisitCounter
from deepnoma.config.schema import AGENT_NAMES, Config
from deepnoma.envs.simulator import NomaSimulator

__all__ = [
    "AGENTS",
    "Agent",
    "CentralQ",
    "DecentralQ",
    "EpsilonGreedy",
    "GreedyPolicy",
    "IndependentQ",
    "JointVisitCounter",
    "make_agent",
]

AGENTS: dict[str, type[Agent]] = {cls.name: cls for cls in (CentralQ, DecentralQ, IndependentQ)}
assert tuple(AGENTS) == AGENT_NAMES, "the registry and the config schema must list the same agents"


def make_agent(cfg: Config, sim: NomaSimulator, seed: int) -> Agent:
    """Build the learner ``cfg.agent`` with its hyper-parameters for ``sim``."""
    return AGENTS[cfg.agent](cfg.agent_config, sim, seed)
