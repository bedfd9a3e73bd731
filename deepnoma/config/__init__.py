"""Typed configs: the schema, the presets in ``configs/`` and the loader with clear errors."""

from deepnoma.config.loader import (
    DEFAULT_PRESET,
    ConfigError,
    apply_overrides,
    available_presets,
    config_dir,
    load_config,
    parse_overrides,
    validate_config,
)
from deepnoma.config.schema import (
    AGENT_NAMES,
    AgentsConfig,
    Cluster,
    Config,
    EpsilonSchedule,
    EvalConfig,
    GridConfig,
    RuntimeConfig,
    ScenarioConfig,
    TabularQConfig,
    TrainConfig,
    UserModel,
)

__all__ = [
    "AGENT_NAMES",
    "DEFAULT_PRESET",
    "AgentsConfig",
    "Cluster",
    "Config",
    "ConfigError",
    "EpsilonSchedule",
    "EvalConfig",
    "GridConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "TabularQConfig",
    "TrainConfig",
    "UserModel",
    "apply_overrides",
    "available_presets",
    "config_dir",
    "load_config",
    "parse_overrides",
    "validate_config",
]
