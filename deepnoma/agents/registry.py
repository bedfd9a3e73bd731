"""The learner registry: ``AGENTS`` by name, and how a config builds one (``make_agent``).

It holds no learner: ``deepnoma.agents`` registers the built-in ones (``LEARNERS``) and
re-exports everything here, so that a module of the package can build a learner by name (a
finished run's, ``deepnoma.agents.finished_run``) without importing every learner back.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence

from pydantic import BaseModel

from deepnoma.agents.base import Agent, SeedLearner, SeedStack
from deepnoma.config.schema import Config
from deepnoma.config.sections import (
    agent_sections,
    register_agent_section,
    unregister_agent_section,
)
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import ConfigError

__all__ = [
    "AGENTS",
    "Learner",
    "learner_problems",
    "make_agent",
    "register_agent",
    "trainability_problems",
    "unregister_agent",
]

Learner = type[Agent] | type[SeedLearner]
"""A learner class: a K-member ``Agent`` or a one-seed ``SeedLearner``."""

AGENTS: dict[str, Learner] = {}
"""Every registered learner by its ``name``: the values ``agent=`` accepts."""


def register_agent(cls: Learner) -> Learner:
    """Add a learner to ``AGENTS`` and its config section ``agents.<name>`` to the schema.

    From then on ``agent=<name>`` selects it, ``agents.<name>.<key>=value`` sets its
    hyper-parameters (a config without the section takes ``config_class``'s defaults) and
    ``train_per_agent.<name>`` in a preset gives its budget. Registering the same class again
    does nothing. Usable as a class decorator.

    Args:
        cls: A concrete ``Agent`` or ``SeedLearner`` subclass declaring ``name`` and
            ``config_class`` (a frozen, strict pydantic model that refuses unknown keys, every
            field with a default).

    Returns:
        ``cls``, unchanged.

    Raises:
        TypeError: If ``cls`` is not a concrete ``Agent`` or ``SeedLearner``, lacks ``name`` or
            ``config_class``,
            its ``config_class`` is not such a model, or the section ``agents.<name>`` is
            registered with another class.
        ValueError: If another learner is registered under the same name.
    """
    what = getattr(cls, "__qualname__", repr(cls))
    learner = isinstance(cls, type) and issubclass(cls, (Agent, SeedLearner))
    if not learner or inspect.isabstract(cls) or getattr(cls, "_container", False):
        raise TypeError(
            f"{what} is not a concrete deepnoma.agents.Agent or deepnoma.agents.SeedLearner "
            "subclass"
        )
    name = getattr(cls, "name", None)
    config_class = getattr(cls, "config_class", None)
    if not isinstance(name, str) or not name.isidentifier():
        raise TypeError(f"{what}.name={name!r}: declare name = '<config section key>'")
    if not (isinstance(config_class, type) and issubclass(config_class, BaseModel)):
        raise TypeError(f"{what}.config_class={config_class!r}: declare its pydantic config class")
    if name in AGENTS and AGENTS[name] is not cls:
        raise ValueError(f"agent name {name!r} of {what} is taken by {AGENTS[name].__qualname__}")
    section = agent_sections().get(name)
    if section is not None and section is not config_class:
        # A built-in name's section is registered by the schema; a learner reusing the name
        # must take its class, or configs written for one would validate for the other.
        raise TypeError(
            f"{what}.config_class is {config_class.__name__}, but the config section "
            f"agents.{name} is {section.__name__}: make them the same, or choose another name"
        )
    register_agent_section(name, config_class)  # checks config_class before AGENTS changes
    AGENTS[name] = cls
    return cls


def unregister_agent(name: str) -> Learner:
    """Remove the learner ``name`` and its config section (the inverse of ``register_agent``).

    For code that registers a learner for a while, such as a test (register in a fixture,
    unregister after it). Configs validated before keep their section.

    Args:
        name: A registered learner's name.

    Returns:
        The learner's class.

    Raises:
        KeyError: If no learner ``name`` is registered.
    """
    if name not in AGENTS:
        raise KeyError(f"agent={name} is not a registered learner; registered: {sorted(AGENTS)}")
    cls = AGENTS.pop(name)
    if name in agent_sections():
        unregister_agent_section(name)
    return cls


def learner_problems(cfg: Config) -> list[str]:
    """What the selected learner ``cfg.agent`` cannot handle in ``cfg`` (its ``check``).

    Args:
        cfg: A validated config.

    Returns:
        One message per problem; empty when the learner can train this scenario.
    """
    cls = AGENTS.get(cfg.agent)
    if cls is None:  # a section registered with register_agent_section alone
        return [
            f"agent={cfg.agent} has a config section but no learner: register its class with "
            "deepnoma.agents.register_agent"
        ]
    return cls.check(cfg.scenario, cfg.agent_config, cfg.train)


def trainability_problems(cfg: Config) -> list[str]:
    """Why ``cfg`` cannot be trained as it stands (empty when it can).

    The selected learner's ``check``, then the scenario-wide ``Config.scenario_problems``.

    Args:
        cfg: A validated config.

    Returns:
        One message per problem.
    """
    return learner_problems(cfg) + cfg.scenario_problems()


def make_agent(
    cfg: Config, sim: NomaSimulator, seed: int | Sequence[int], batch_size: int | None = None
) -> Agent:
    """Build the learner ``cfg.agent`` with its hyper-parameters for ``sim``, as an ``Agent``.

    Args:
        cfg: A validated config.
        sim: The simulator the learner acts in (sizes, device).
        seed: The learner's seed, or one per member (K seeds: a stack of K members).
        batch_size: B, each member's env copies (needed to stack ``SeedLearner`` members;
            default ``sim.batch_size // K``).

    Raises:
        ConfigError: If the learner's ``check`` refuses ``cfg``.
    """
    problems = learner_problems(cfg)
    if problems:
        raise ConfigError(f"cannot build agent={cfg.agent}:\n  " + "\n  ".join(problems))
    seeds = [int(seed)] if isinstance(seed, int) else [int(s) for s in seed]
    cls = AGENTS[cfg.agent]
    if issubclass(cls, Agent):
        return cls(cfg.agent_config, sim, seeds)  # type: ignore[call-arg]
    b = sim.batch_size // len(seeds) if batch_size is None else batch_size
    members = [cls(cfg.agent_config, sim, s) for s in seeds]  # type: ignore[call-arg]
    if len(members) > 1:
        fused = cls.ensemble(members, b, exact=not cfg.train.fuse_networks)
        if fused is not None:
            return fused
    return SeedStack(members, b)
