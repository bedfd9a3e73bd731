"""A plugin: a learner of your own, registered when deepnoma imports this file.

    DEEPNOMA_PLUGINS=examples/plugin_learner.py python train.py config=tiny_2uav agent=plugin_q

``PluginQ`` is the joint Q-table under another name, with a config class of its own (one more
hyper-parameter than ``central_q``'s, here unused by the update) to show where a learner's
settings live; a real plugin overrides ``update`` and friends (see ``deepnoma.agents.Agent``).
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel, Field

from deepnoma.agents import CentralQ, register_agent
from deepnoma.config.schema import TabularQConfig


class PluginQConfig(TabularQConfig):
    """``agents.plugin_q``: ``central_q``'s keys plus a note for the run's records."""

    note: str = Field("", max_length=200)


class PluginQ(CentralQ):
    """The joint Q-table learner registered as ``plugin_q``."""

    name: ClassVar[str] = "plugin_q"
    config_class: ClassVar[type[BaseModel]] = PluginQConfig


register_agent(PluginQ)
