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
    Cluster,
    Config,
    GridConfig,
    RuntimeConfig,
    ScenarioConfig,
    UserModel,
)

__all__ = [
    "DEFAULT_PRESET",
    "Cluster",
    "Config",
    "ConfigError",
    "GridConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "UserModel",
    "apply_overrides",
    "available_presets",
    "config_dir",
    "load_config",
    "parse_overrides",
    "validate_config",
]
