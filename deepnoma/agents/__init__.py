"""Learners, by name: the registry ``train.py`` and ``evaluate.py`` build them from.

A learner is a concrete ``Agent`` subclass that owns its contract: its ``name``, its
``config_class``, what it cannot handle (``check``) and its optional capabilities
(``has_joint_q``). ``LEARNERS`` below lists the built-in ones; ``register_agent`` checks a
class's contract against the config schema and adds it to ``AGENTS``. The config schema sits
below this package, so its learner sections (``deepnoma.config.schema.AgentsConfig``) are
still written there, one field per learner; ``register_agent`` says which field a learner
without one lacks.
"""

from __future__ import annotations

import inspect

from pydantic import BaseModel

from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.central_q import CentralQ
from deepnoma.agents.decentral_q import DecentralQ, IndependentQ, JointVisitCounter
from deepnoma.agents.deep_common import DeepQLearner
from deepnoma.agents.dqn import DQN
from deepnoma.agents.idqn import IDQN
from deepnoma.agents.linear_sarsa import LinearSarsa
from deepnoma.agents.qmix import QMIX
from deepnoma.agents.vdn import VDN
from deepnoma.config.schema import AGENT_NAMES, AgentsConfig, Config
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import ConfigError

__all__ = [
    "AGENTS",
    "DQN",
    "IDQN",
    "LEARNERS",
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
    "learner_problems",
    "make_agent",
    "register_agent",
    "trainability_problems",
]

LEARNERS: tuple[type[Agent], ...] = (
    CentralQ,
    DecentralQ,
    IndependentQ,
    LinearSarsa,
    DQN,
    IDQN,
    VDN,
    QMIX,
)
"""The built-in learners; adding one to this tuple registers it."""

AGENTS: dict[str, type[Agent]] = {}
"""Every registered learner by its ``name``: the values ``agent=`` accepts."""


def register_agent(cls: type[Agent]) -> type[Agent]:
    """Add a learner to ``AGENTS`` once its contract matches the config schema.

    Usable as a class decorator.

    Args:
        cls: A concrete ``Agent`` subclass declaring ``name`` and ``config_class``.

    Returns:
        ``cls``, unchanged.

    Raises:
        TypeError: If ``cls`` is not a concrete ``Agent``, lacks ``name`` or ``config_class``,
            or ``AgentsConfig`` has no section ``name`` of type ``config_class``.
        ValueError: If another learner is registered under the same name.
    """
    what = getattr(cls, "__qualname__", repr(cls))
    if not (isinstance(cls, type) and issubclass(cls, Agent)) or inspect.isabstract(cls):
        raise TypeError(f"{what} is not a concrete deepnoma.agents.Agent subclass")
    name = getattr(cls, "name", None)
    config_class = getattr(cls, "config_class", None)
    if not isinstance(name, str) or not name.isidentifier():
        raise TypeError(f"{what}.name={name!r}: declare name = '<config section key>'")
    if not (isinstance(config_class, type) and issubclass(config_class, BaseModel)):
        raise TypeError(f"{what}.config_class={config_class!r}: declare its pydantic config class")
    if name in AGENTS and AGENTS[name] is not cls:
        raise ValueError(f"agent name {name!r} of {what} is taken by {AGENTS[name].__qualname__}")
    section = AgentsConfig.model_fields.get(name)
    if section is None:
        cc = config_class.__name__
        raise TypeError(
            f"{what} (name={name!r}) has no config section: add "
            f"`{name}: {cc} = Field(default_factory={cc})` to AgentsConfig in "
            "deepnoma/config/schema.py"
        )
    if section.annotation is not config_class:
        raise TypeError(
            f"{what}.config_class is {config_class.__name__}, but AgentsConfig.{name} is "
            f"{getattr(section.annotation, '__name__', section.annotation)}: make them the same"
        )
    AGENTS[name] = cls
    return cls


for _learner in LEARNERS:
    register_agent(_learner)

if set(AGENTS) != set(AGENT_NAMES):  # a config section without a learner
    raise ImportError(f"agent registry {sorted(AGENTS)} != config sections {sorted(AGENT_NAMES)}")


def learner_problems(cfg: Config) -> list[str]:
    """What the selected learner ``cfg.agent`` cannot handle in ``cfg`` (its ``check``).

    Args:
        cfg: A validated config.

    Returns:
        One message per problem; empty when the learner can train this scenario.
    """
    return AGENTS[cfg.agent].check(cfg.scenario, cfg.agent_config, cfg.train)


def trainability_problems(cfg: Config) -> list[str]:
    """Why ``cfg`` cannot be trained as it stands (empty when it can).

    The selected learner's ``check``, then the scenario-wide ``Config.scenario_problems``.

    Args:
        cfg: A validated config.

    Returns:
        One message per problem.
    """
    return learner_problems(cfg) + cfg.scenario_problems()


def make_agent(cfg: Config, sim: NomaSimulator, seed: int) -> Agent:
    """Build the learner ``cfg.agent`` with its hyper-parameters for ``sim``.

    Raises:
        ConfigError: If the learner's ``check`` refuses ``cfg``.
    """
    problems = learner_problems(cfg)
    if problems:
        raise ConfigError(f"cannot build agent={cfg.agent}:\n  " + "\n  ".join(problems))
    return AGENTS[cfg.agent](cfg.agent_config, sim, seed)
