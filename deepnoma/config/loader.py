"""Presets, overrides and readable validation errors.

A config is a preset ``configs/<name>.yaml`` merged with ``key.sub=value`` overrides (OmegaConf
dotlist syntax, the same as Hydra's), then validated against ``deepnoma.config.schema.Config``.
Every failure raises ``ConfigError`` whose message names the key path, the bad value and what
is allowed, with a did-you-mean for misspelt keys and presets.
"""

from __future__ import annotations

import difflib
import os
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from pydantic import BaseModel, ValidationError

from deepnoma.config.schema import Config

__all__ = [
    "ConfigError",
    "apply_overrides",
    "available_presets",
    "config_dir",
    "load_config",
    "parse_overrides",
    "validate_config",
]

DEFAULT_PRESET = "paper_2uav"


class ConfigError(ValueError):
    """A config that cannot be used; the message says which key, which value and the fix."""


def config_dir() -> Path:
    """The preset folder: ``$DEEPNOMA_CONFIG_DIR`` if set, else ``configs/`` of the repository."""
    env = os.environ.get("DEEPNOMA_CONFIG_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "configs"


def available_presets(directory: str | Path | None = None) -> list[str]:
    """Names of the presets (YAML files) in the preset folder, sorted."""
    folder = Path(directory) if directory else config_dir()
    return sorted(p.stem for p in folder.glob("*.yaml"))


def _did_you_mean(word: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'? " if close else ""


def _unwrap(annotation: Any) -> list[Any]:
    """The classes an annotation may hold (Optional/list/Annotated peeled off)."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _unwrap(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType, list, tuple, dict):
        return [t for a in typing.get_args(annotation) for t in _unwrap(a)]
    return [annotation]


def _model_at(loc: Sequence[int | str]) -> type[BaseModel] | None:
    """The schema model that owns the last key of ``loc`` (for did-you-mean), if any."""
    model: type[BaseModel] | None = Config
    for part in loc[:-1]:
        if model is None:
            return None
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        if field is None:
            return None
        subs = [t for t in _unwrap(field.annotation) if isinstance(t, type)]
        model = next((t for t in subs if issubclass(t, BaseModel)), None)
    return model


def _format_error(err: dict[str, Any]) -> str:
    loc = [p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
    path = ".".join(str(p) for p in loc) or "config"
    kind, msg, value = err["type"], err["msg"], err.get("input")
    if kind == "extra_forbidden":
        owner = _model_at(loc)
        allowed = sorted(owner.model_fields) if owner else []
        return (
            f"{path}: unknown key; {_did_you_mean(str(loc[-1]), allowed)}"
            f"allowed keys here: {', '.join(allowed)}"
        )
    if kind == "value_error":
        return f"{path}: {msg.removeprefix('Value error, ')}"
    if kind == "literal_error":
        expected = [e.strip(" '") for e in err.get("ctx", {}).get("expected", "").split(",")]
        expected = [e.removeprefix("or ").strip(" '") for e in expected]
        return f"{path} = {value!r}: {_did_you_mean(str(value), expected)}{msg}"
    return f"{path} = {value!r}: {msg}"


def parse_overrides(overrides: Sequence[str]) -> list[tuple[str, Any]]:
    """Split ``key.sub=value`` strings into ``(key, value)`` with YAML-typed values.

    ``scenario.n_uavs=4`` gives an int, ``scenario.hover=true`` a bool and
    ``scenario.start=[[1,1],[2,2]]`` a nested list; an index selects a list item
    (``scenario.users.clusters.0.p=0.5``).

    Raises:
        ConfigError: If an override is not of the form ``key=value`` or its value cannot be parsed.
    """
    parsed = []
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key or key.startswith("-"):
            raise ConfigError(
                f"override {item!r} is not of the form key.sub=value "
                "(example: scenario.n_uavs=4; list values: scenario.start=[[1,1],[2,2]])"
            )
        try:
            typed = OmegaConf.to_container(OmegaConf.from_dotlist([f"v={value}"]))["v"]
        except OmegaConfBaseException as exc:
            raise ConfigError(f"cannot parse the value of override {item!r}: {exc}") from exc
        parsed.append((key, typed))
    return parsed


def _apply(base: DictConfig, key: str, value: Any) -> None:
    try:
        OmegaConf.update(base, key, value, merge=True, force_add=True)
    except (OmegaConfBaseException, IndexError, KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"cannot apply override {key}={value!r}: {exc}") from exc


def load_config(
    preset: str = DEFAULT_PRESET,
    overrides: Sequence[str] = (),
    config_dir: str | Path | None = None,
) -> Config:
    """Load a preset, apply overrides and validate the result.

    Args:
        preset: Name of a YAML file in the preset folder (without ``.yaml``).
        overrides: ``key.sub=value`` strings, applied in order.
        config_dir: Preset folder; ``deepnoma.config.config_dir()`` when None.

    Returns:
        The validated ``Config``.

    Raises:
        ConfigError: Unknown preset, bad override syntax, or a config that fails validation.
    """
    folder = Path(config_dir) if config_dir else globals()["config_dir"]()
    path = folder / f"{preset}.yaml"
    if not path.is_file():
        names = available_presets(folder)
        raise ConfigError(
            f"config={preset!r}: no preset {path.name} in {folder}; "
            f"{_did_you_mean(preset, names)}available: {', '.join(names)}"
        )
    try:
        base = OmegaConf.load(path)
    except (OmegaConfBaseException, OSError, ValueError) as exc:
        raise ConfigError(f"cannot read preset {path}: {exc}") from exc
    if not isinstance(base, DictConfig):
        raise ConfigError(f"preset {path} must hold a mapping at its top level")
    return apply_overrides(
        _with_agent_budget(base, overrides, preset), overrides, source=f"config={preset}"
    )


def _with_agent_budget(base: DictConfig, overrides: Sequence[str], preset: str) -> DictConfig:
    """Merge the preset's ``train_per_agent.<agent>`` into ``train`` for the chosen agent.

    A preset may tune the training budget per learner (a DQN wants fewer parallel copies than a
    tabular learner); command-line overrides still win, as they are applied afterwards.
    """
    per_agent = base.pop("train_per_agent", None)
    if per_agent is None:
        return base
    agent = base.get("agent", "central_q")
    for key, value in parse_overrides(overrides):
        if key == "agent":
            agent = value
    from deepnoma.config.schema import AGENT_NAMES

    unknown = [k for k in per_agent if k not in AGENT_NAMES]
    if unknown:
        raise ConfigError(
            f"config={preset}: train_per_agent.{unknown[0]} is not a learner; "
            f"{_did_you_mean(str(unknown[0]), AGENT_NAMES)}choose from {list(AGENT_NAMES)}"
        )
    if agent in per_agent:
        base["train"] = OmegaConf.merge(base.get("train", {}), per_agent[agent])
    return base


def apply_overrides(
    base: DictConfig | dict[str, Any], overrides: Sequence[str], source: str = "config"
) -> Config:
    """Apply ``key.sub=value`` overrides to a config tree and validate the result.

    Args:
        base: A config tree (an OmegaConf ``DictConfig`` or a plain nested dict, e.g. a run's
            saved config).
        overrides: Override strings, applied in order.
        source: Where the tree came from, for messages.

    Raises:
        ConfigError: For a bad override or an invalid result.
    """
    tree = base if isinstance(base, DictConfig) else OmegaConf.create(base)
    for key, value in parse_overrides(overrides):
        _apply(tree, key, value)
    try:
        data = OmegaConf.to_container(tree, resolve=True)
    except OmegaConfBaseException as exc:
        raise ConfigError(f"cannot resolve {source}: {exc}") from exc
    return validate_config(data, source=source)


def validate_config(data: Any, source: str = "config") -> Config:
    """Validate a plain nested dict against the schema.

    Raises:
        ConfigError: Listing every problem, one per line.
    """
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        lines = [_format_error(e) for e in exc.errors()]
        raise ConfigError(f"invalid {source}:\n  " + "\n  ".join(lines)) from None
