"""Typed configs: the schema, the presets (``configs/``) and a loader with clear errors.

The names below are loaded on first use (PEP 562), so that importing a torch-free part of the
package (``deepnoma.config.presets``, ``deepnoma.config.learners``, ``deepnoma.config.sections``)
does not import the schema, whose scenario part needs torch: the programs' ``--help`` lists the
presets and the learners' sections without it. ``from deepnoma.config import load_config``
works as with plain imports.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from deepnoma.config.loader import (
        ConfigError,
        apply_overrides,
        channel_params_from_preset,
        check_learner_overrides,
        load_config,
        parse_overrides,
        read_yaml_file,
        resolve_config_path,
        validate_complete_config,
        validate_config,
    )
    from deepnoma.config.presets import DEFAULT_PRESET, available_presets, config_dir
    from deepnoma.config.schema import (
        AGENT_NAMES,
        AgentsConfig,
        Cluster,
        Config,
        Count,
        EpsilonSchedule,
        EvalConfig,
        GridConfig,
        RuntimeConfig,
        ScenarioConfig,
        TabularQConfig,
        TrainConfig,
        UserModel,
    )
    from deepnoma.config.sections import (
        agent_names,
        agent_sections,
        register_agent_section,
        unregister_agent_section,
    )

_WHERE = {
    "deepnoma.config.loader": (
        "ConfigError",
        "apply_overrides",
        "channel_params_from_preset",
        "check_learner_overrides",
        "load_config",
        "parse_overrides",
        "read_yaml_file",
        "resolve_config_path",
        "validate_complete_config",
        "validate_config",
    ),
    "deepnoma.config.presets": ("DEFAULT_PRESET", "available_presets", "config_dir"),
    "deepnoma.config.schema": (
        "AGENT_NAMES",
        "AgentsConfig",
        "Cluster",
        "Config",
        "Count",
        "EpsilonSchedule",
        "EvalConfig",
        "GridConfig",
        "RuntimeConfig",
        "ScenarioConfig",
        "TabularQConfig",
        "TrainConfig",
        "UserModel",
    ),
    "deepnoma.config.sections": (
        "agent_names",
        "agent_sections",
        "register_agent_section",
        "unregister_agent_section",
    ),
}
_MODULE_OF = {name: module for module, names in _WHERE.items() for name in names}

__all__ = [
    "AGENT_NAMES",
    "DEFAULT_PRESET",
    "AgentsConfig",
    "Cluster",
    "Config",
    "ConfigError",
    "Count",
    "EpsilonSchedule",
    "EvalConfig",
    "GridConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "TabularQConfig",
    "TrainConfig",
    "UserModel",
    "agent_names",
    "agent_sections",
    "apply_overrides",
    "available_presets",
    "channel_params_from_preset",
    "check_learner_overrides",
    "config_dir",
    "load_config",
    "parse_overrides",
    "read_yaml_file",
    "register_agent_section",
    "resolve_config_path",
    "unregister_agent_section",
    "validate_complete_config",
    "validate_config",
]


def __getattr__(name: str) -> Any:
    """Import the module defining ``name`` on first use, and keep the value here."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'deepnoma.config' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
