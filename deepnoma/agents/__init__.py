"""Learners, by name: the registry ``train.py`` and ``evaluate.py`` build them from.

A learner is a concrete ``Agent`` subclass (K members with a leading member axis) or
``SeedLearner`` subclass (written for one seed, stacked by running its members in turn) that
owns its contract (``deepnoma.agents.base.LearnerSpec``): its ``name``, its ``config_class``,
what it cannot handle (``check``) and its declared capabilities (``kind``, ``learns``,
``has_joint_q``, ``reads``, ``discount``). ``LEARNERS`` below lists the built-in ones;
``register_agent`` checks a class's contract, adds it to ``AGENTS`` and registers its config
section ``agents.<name>`` (``deepnoma.config.sections``), from which the config schema,
``agent=``'s choices and the programs' help derive. A new learner is one module and one line:
an entry in ``LEARNERS``, or ``register_agent(MyLearner)`` in a module of your own (imported
before its config is loaded). ``make_agent`` builds any of them as an ``Agent``.
"""

from __future__ import annotations

from deepnoma.agents.base import (
    Agent,
    EpsilonGreedy,
    GreedyPolicy,
    LearnerSpec,
    SeedLearner,
    SeedStack,
    StackedPolicy,
)
from deepnoma.agents.central_q import CentralQ
from deepnoma.agents.decentral_q import DecentralQ, IndependentQ, JointVisitCounter
from deepnoma.agents.deep_common import DeepQLearner
from deepnoma.agents.dqn import DQN
from deepnoma.agents.greedy_gq import GreedyGQ
from deepnoma.agents.idqn import IDQN
from deepnoma.agents.linear_common import LinearJointLearner
from deepnoma.agents.linear_q import LinearQLearning
from deepnoma.agents.linear_sarsa import LinearSarsa
from deepnoma.agents.off_policy import GTD2, TDC, EmphaticTD, OffPolicyNStepTD, OffPolicyTD
from deepnoma.agents.prediction import LSTD, GradientMC, NStepTD, PredictionLearner, SemiGradientTD
from deepnoma.agents.qmix import QMIX
from deepnoma.agents.registry import (
    AGENTS,
    Learner,
    learner_problems,
    make_agent,
    register_agent,
    trainability_problems,
    unregister_agent,
)
from deepnoma.agents.vdn import VDN
from deepnoma.config.schema import AGENT_NAMES

__all__ = [
    "AGENTS",
    "DQN",
    "GTD2",
    "IDQN",
    "LEARNERS",
    "LSTD",
    "QMIX",
    "TDC",
    "VDN",
    "Agent",
    "CentralQ",
    "DecentralQ",
    "DeepQLearner",
    "EmphaticTD",
    "EpsilonGreedy",
    "GradientMC",
    "GreedyGQ",
    "GreedyPolicy",
    "IndependentQ",
    "JointVisitCounter",
    "LearnerSpec",
    "LinearJointLearner",
    "LinearQLearning",
    "LinearSarsa",
    "NStepTD",
    "OffPolicyNStepTD",
    "OffPolicyTD",
    "PredictionLearner",
    "SeedLearner",
    "SeedStack",
    "SemiGradientTD",
    "StackedPolicy",
    "learner_problems",
    "make_agent",
    "register_agent",
    "trainability_problems",
    "unregister_agent",
]

LEARNERS: tuple[Learner, ...] = (
    CentralQ,
    DecentralQ,
    IndependentQ,
    LinearSarsa,
    DQN,
    IDQN,
    VDN,
    QMIX,
    LinearQLearning,
    GreedyGQ,
    GradientMC,
    SemiGradientTD,
    NStepTD,
    LSTD,
    OffPolicyTD,
    OffPolicyNStepTD,
    GTD2,
    TDC,
    EmphaticTD,
)
"""The built-in learners; adding one to this tuple registers it."""

for _learner in LEARNERS:
    register_agent(_learner)

if set(AGENT_NAMES) - set(AGENTS):  # a built-in config section without its learner
    raise ImportError(f"config sections {sorted(set(AGENT_NAMES) - set(AGENTS))} have no learner")
