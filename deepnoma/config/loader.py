"""Presets, overrides and readable validation errors.

A config is a YAML file merged with ``key.sub=value`` overrides (OmegaConf dotlist syntax, the
same as Hydra's), then validated against ``deepnoma.config.schema.Config``. The file is a preset
(``configs/<name>.yaml`` at the root of a checkout, shipped inside the wheel as
``deepnoma/configs/``, or the folder ``$DEEPNOMA_CONFIG_DIR``) named without its extension, or a
YAML file of your own given by its path (``config=path/to/my.yaml``, the extension optional).
``logger=csv`` is short for ``logger.backend=csv``. Every failure raises ``ConfigError`` whose
message names the file or the key path, the bad value and what is allowed, with a did-you-mean
for misspelt keys and presets, and the line and column of a YAML syntax error.
"""

from __future__ import annotations

import difflib
import io
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationKeyError, OmegaConfBaseException
from pydantic import BaseModel, ValidationError

from deepnoma.config.presets import DEFAULT_PRESET, available_presets, config_dir
from deepnoma.config.schema import AgentsConfig, Config
from deepnoma.config.sections import agent_names, agent_sections
from deepnoma.errors import ConfigError
from deepnoma.physics import ChannelModel
from deepnoma.scenario.registry import CHANNEL_MODELS, USER_MODELS

__all__ = [
    "DEFAULT_PRESET",
    "ConfigError",
    "apply_overrides",
    "available_presets",
    "channel_params_from_preset",
    "check_learner_overrides",
    "check_yaml_size",
    "config_dir",
    "load_config",
    "missing_config_keys",
    "other_learner_overrides",
    "parse_overrides",
    "read_yaml_file",
    "resolve_config_path",
    "validate_complete_config",
    "validate_config",
]

YAML_SUFFIXES = (".yaml", ".yml")


def resolve_config_path(config: str, directory: str | Path | None = None) -> Path:
    """The YAML file that ``config=`` names: a preset, or a file given by its path.

    ``config`` is a preset name when it has no ``/`` and no YAML extension (``tiny_2uav`` is
    ``<preset folder>/tiny_2uav.yaml``); otherwise it is a path, absolute or relative to the
    working directory, with or without its ``.yaml``/``.yml`` extension (``~`` expands). A bare
    file name with an extension that is not in the working directory is looked up in the preset
    folder.

    Args:
        config: What the user gave as ``config=``.
        directory: Preset folder; ``config_dir()`` when None.

    Returns:
        The path of an existing file.

    Raises:
        ConfigError: If no such preset or file exists, naming where it looked and the presets.
    """
    folder = Path(directory) if directory else config_dir()
    if not config:
        raise ConfigError(f"config= is empty: give a preset ({_preset_list(folder)}) or a path")
    as_path = "/" in config or os.sep in config or config.startswith("~")
    if not as_path and not config.endswith(YAML_SUFFIXES):
        path = folder / f"{config}.yaml"
        if path.is_file():
            return path
        if not folder.is_dir():
            raise ConfigError(
                f"config={config!r}: the preset folder {folder} does not exist; unset "
                "DEEPNOMA_CONFIG_DIR or point it at a folder of YAML presets"
            )
        raise ConfigError(
            f"config={config!r}: no preset {path.name} in {folder}; "
            f"{_did_you_mean(config, available_presets(folder))}available: "
            f"{_preset_list(folder)}; a file of your own works too: config=path/to/my.yaml"
        )
    path = Path(config).expanduser()
    if path.suffix in YAML_SUFFIXES:
        tried = [path] if as_path else [path, folder / path.name]
    else:
        tried = [path.with_name(path.name + suffix) for suffix in YAML_SUFFIXES]
    for candidate in tried:
        if candidate.is_file():
            return candidate
    if path.is_dir():
        raise ConfigError(
            f"config={config!r} is a folder: give one YAML file in it (config={path}/NAME.yaml), "
            f"or use it as the preset folder: DEEPNOMA_CONFIG_DIR={path} and config=NAME"
        )
    raise ConfigError(
        f"config={config!r}: no such file {' or '.join(str(p) for p in tried)}; "
        f"give the path of a .yaml file, or a preset: {_preset_list(folder)}"
    )


def _preset_list(folder: Path) -> str:
    return ", ".join(available_presets(folder)) or "(none)"


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """``line L, column C: problem (context)`` of a YAML error, 1-based like an editor's."""
    if not isinstance(exc, yaml.MarkedYAMLError):
        return str(exc).replace("\n", " ")
    mark, start = exc.problem_mark or exc.context_mark, exc.context_mark
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
    what = exc.problem or "syntax error"
    context = f" ({exc.context})" if exc.context else ""
    if exc.context and start is not None and start is not mark:
        # Where the unclosed bracket or the mapping begins: often the line to fix.
        context = f" ({exc.context} at line {start.line + 1}, column {start.column + 1})"
    hint = "; a key may appear only once in a mapping" if "duplicate key" in what else ""
    return f"{where}{what}{context}{hint}"


MAX_YAML_NODES = 2**22
"""The most YAML nodes (scalars, lists, mappings) a config file or override value may hold once
its aliases are expanded: room for the ``users.prob_map`` of the largest grid (2^20 cells)
several times over, far below what an alias chain (``&a [*b, *b, ...]``) can make."""

MAX_YAML_DEPTH = 100
"""The deepest a config file or override value may nest lists and mappings."""


class _YamlTooLarge(Exception):
    """A YAML text whose tree, aliases expanded, is larger or deeper than the bounds."""


class _BoundedComposer(yaml.SafeLoader):
    """PyYAML's composer that counts a document's nodes, aliases expanded, as it composes.

    Composing follows the text once (an alias is a reference to a node already composed), so
    the expanded size of every node is known, bottom up, before any value is constructed:
    a document above ``MAX_YAML_NODES`` expanded nodes or ``MAX_YAML_DEPTH`` levels is
    refused before its tree exists.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._sizes: dict[int, int] = {}
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            node = super().compose_node(parent, index)
            if id(node) not in self._sizes:
                raise _YamlTooLarge("holds an alias to a list or mapping that contains it")
            return node
        self._depth += 1
        if self._depth > MAX_YAML_DEPTH:
            raise _YamlTooLarge(f"nests lists or mappings more than {MAX_YAML_DEPTH} deep")
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if isinstance(node, yaml.SequenceNode):
            size = 1 + sum(self._sizes[id(child)] for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            size = 1 + sum(self._sizes[id(k)] + self._sizes[id(v)] for k, v in node.value)
        else:
            size = 1
        if size > MAX_YAML_NODES:
            raise _YamlTooLarge(
                f"expands to more than {MAX_YAML_NODES:,} values once its aliases (*name) are "
                "expanded"
            )
        self._sizes[id(node)] = size
        return node


def check_yaml_size(text: str, what: str) -> None:
    """Refuse a YAML text too large or too deep to be a config, before its tree is built.

    An alias chain of a few lines (``a1: &a1 [*a0, *a0, ...]``, nine levels of nine) expands to
    hundreds of millions of values, and a value nested thousands deep exhausts Python's stack:
    both are refused from the node graph that PyYAML composes in one pass over the text.

    Args:
        text: The YAML text (a file's content or an override's value).
        what: What it is, for the message ("config file x.yaml", "override seed=...").

    Raises:
        ConfigError: Naming ``what``, if the document holds more than ``MAX_YAML_NODES`` nodes
            with its aliases expanded, nests deeper than ``MAX_YAML_DEPTH``, or holds a
            recursive alias.
        yaml.YAMLError: If the text is not valid YAML (the caller words it).
    """
    loader = _BoundedComposer(text)
    try:
        while loader.check_node():  # every document of the stream
            loader.get_node()
    except _YamlTooLarge as exc:
        raise ConfigError(f"{what} {exc}: a config cannot be that large; fix it") from None
    finally:
        loader.dispose()


def read_yaml_file(path: str | Path, what: str = "config file") -> DictConfig:
    """Read a YAML file whose top level is a mapping.

    Uses OmegaConf's YAML loader, so a file reads as an override would (``2e7`` is a float) and a
    key given twice is an error, not silently the last one.

    Args:
        path: The file.
        what: What the file is, for messages ("preset", "run config", ...).

    Raises:
        ConfigError: If the file cannot be read, is not valid YAML (with the line and column),
            or does not hold a mapping at its top level.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc}") from None
    try:
        check_yaml_size(text, f"{what} {path}")
        tree = OmegaConf.load(io.StringIO(text))
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"{what} {path} is not valid YAML: {_yaml_problem(exc)}; fix the file"
        ) from None
    except OSError:  # OmegaConf's word for a top level that is a single value
        tree = None
    except ConfigError:
        raise
    except (OmegaConfBaseException, ValueError) as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc}") from None
    if not isinstance(tree, DictConfig):
        raise ConfigError(
            f"{what} {path} must hold a mapping (key: value lines such as `seed: 0`) at its "
            "top level, not a list or a single value"
        )
    if not tree:
        raise ConfigError(
            f"{what} {path} holds no keys (it is empty, or only comments): give the keys that "
            "differ from the defaults (e.g. `scenario: {name: my_scenario}`), or name a preset"
        )
    return tree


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


def _keys(model: type[BaseModel]) -> dict[str, Any]:
    """The keys ``model`` accepts, each with its annotation.

    ``AgentsConfig``'s keys are the registered learner sections, not fields of its own; a
    channel model's keys leave out those it inherits but does not use (``unused_keys``: refused
    when given, never saved).
    """
    if issubclass(model, AgentsConfig):
        return dict(agent_sections())
    unused: frozenset[str] = getattr(model, "unused_keys", frozenset())
    return {
        name: field.annotation for name, field in model.model_fields.items() if name not in unused
    }


def _registered(model: type[BaseModel], value: Mapping[str, Any]) -> type[BaseModel]:
    """The registered class a scenario part's ``model`` names (``model`` itself otherwise).

    A scenario section's annotation is its registry's base; its keys are those of the class
    the section's ``model`` picks (the registry's default when absent).
    """
    for registry in (CHANNEL_MODELS, USER_MODELS):
        if registry.base is not None and issubclass(model, registry.base):
            try:
                return registry.get(value.get("model", registry.default))
            except ValueError:  # an unknown name: validation names it
                return model
    return model


def _sub_model(annotation: Any) -> type[BaseModel] | None:
    """The schema model an annotation holds (through Optional, list, ...), if any."""
    subs = [t for t in _unwrap(annotation) if isinstance(t, type)]
    return next((t for t in subs if issubclass(t, BaseModel)), None)


def _model_at(loc: Sequence[int | str]) -> type[BaseModel] | None:
    """The schema model that owns the last key of ``loc`` (for did-you-mean), if any."""
    model: type[BaseModel] | None = Config
    for part in loc[:-1]:
        if model is None:
            return None
        if isinstance(part, int):
            continue
        keys = _keys(model)
        if part not in keys:
            return None
        model = _sub_model(keys[part])
    return model


def _format_error(err: Mapping[str, Any]) -> str:
    loc = [p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
    path = ".".join(str(p) for p in loc) or "config"
    kind, msg, value = err["type"], err["msg"], err.get("input")
    if kind == "extra_forbidden":
        owner = _model_at(loc)
        allowed = sorted(_keys(owner)) if owner else []
        # A learner's section exists once the learner is registered: say so where they are.
        here = "the registered learners" if owner is AgentsConfig else "allowed keys here"
        return (
            f"{path}: unknown key; {_did_you_mean(str(loc[-1]), allowed)}"
            f"{here}: {', '.join(allowed)}"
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
    (``scenario.users.clusters.0.p=0.5``). ``logger=NAME`` is short for
    ``logger.backend=NAME`` (the Hydra-style choice of a logger).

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
            check_yaml_size(value, f"override {key}=")
            # A DictConfig's container is a dict (to_container is typed for any config node).
            box = cast(
                "dict[str, Any]", OmegaConf.to_container(OmegaConf.from_dotlist([f"v={value}"]))
            )
            typed = box["v"]
        except yaml.YAMLError as exc:
            # The line and column are those of the value alone: the problem says enough.
            problem = exc.problem if isinstance(exc, yaml.MarkedYAMLError) else None
            context = getattr(exc, "context", None)
            context = f" ({context})" if context else ""
            raise ConfigError(
                f"cannot parse the value of override {item!r}: {problem or exc}{context}; "
                "close every [ and {, and quote text holding special characters "
                "(example: scenario.start=[[1,1],[2,2]])"
            ) from None
        except OmegaConfBaseException as exc:
            raise ConfigError(f"cannot parse the value of override {item!r}: {exc}") from exc
        if key == "logger" and isinstance(typed, str):
            key = "logger.backend"
        parsed.append((key, typed))
    return parsed


def other_learner_overrides(agents: Sequence[str], overrides: Sequence[str]) -> list[str]:
    """The overrides that set a key of a learner none of ``agents`` is: they would change nothing.

    ``agent=dqn agents.central_q.alpha=0.5`` trains dqn; the central_q key is dropped from the
    run's config (which holds the chosen learner's section only), so the programs refuse it
    (``train.py``) or, in a sweep, refuse a key that no job's learner reads.

    Args:
        agents: The learners the command trains (one; a sweep's every job's).
        overrides: The ``key=value`` overrides.

    Returns:
        The offending overrides (``agents.<name>.<key>=<value>``), in order.
    """
    out = []
    for item in overrides:
        parts = item.partition("=")[0].split(".")
        if parts[0] == "agents" and len(parts) > 1 and parts[1] not in agents:
            out.append(item)
    return out


def check_learner_overrides(agents: Sequence[str], overrides: Sequence[str]) -> None:
    """Refuse the overrides of ``other_learner_overrides``, naming the first and the fix.

    Raises:
        ConfigError: If an override sets a key of a learner that is not trained.
    """
    unused = other_learner_overrides(agents, overrides)
    if unused:
        learner = unused[0].partition("=")[0].split(".")[1]
        names = [f"agent={a}" for a in dict.fromkeys(agents)]
        trained = f"{' and '.join(names)} {'is' if len(names) == 1 else 'are'} trained"
        raise ConfigError(
            f"{unused[0]} sets a key of the learner {learner}, but {trained}: it would change "
            f"nothing; drop it, or train agent={learner}"
        )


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
    """Load a preset or a YAML file, apply overrides and validate the result.

    Args:
        preset: A preset name (a YAML file of the preset folder, without ``.yaml``) or the
            path of a YAML file of your own (see ``resolve_config_path``).
        overrides: ``key.sub=value`` strings, applied in order.
        config_dir: Preset folder; ``deepnoma.config.config_dir()`` when None.

    Returns:
        The validated ``Config``.

    Raises:
        ConfigError: Unknown preset or missing file, a file that is not valid YAML, bad
            override syntax, or a config that fails validation.
    """
    path = resolve_config_path(preset, config_dir)
    base = read_yaml_file(path, what="preset" if path.parent == _folder(config_dir) else "config")
    return apply_overrides(
        _with_agent_budget(base, overrides, preset), overrides, source=f"config={preset}"
    )


# Here rather than a ChannelModel classmethod: the schema imports the physics, so the physics
# reading presets would be an import circle (tests/test_layers.py keeps the physics a leaf).
def channel_params_from_preset(name: str, config_dir: str | Path | None = None) -> ChannelModel:
    """The ``scenario.channel`` section of a preset: the physics parameters of its scenario.

    Args:
        name: A preset name or a YAML file's path, as for ``load_config``.
        config_dir: The preset folder; ``config_dir()`` when None.

    Returns:
        The validated channel model (``physics.ChannelModel``) of the preset.

    Raises:
        ConfigError: If the preset is missing or invalid.
    """
    return load_config(name, config_dir=config_dir).scenario.channel


def _folder(directory: str | Path | None) -> Path:
    return Path(directory) if directory else config_dir()


def _with_agent_budget(base: DictConfig, overrides: Sequence[str], preset: str) -> DictConfig:
    """Merge the preset's ``train_per_agent.<agent>`` into ``train`` for the chosen agent.

    A preset may tune the training budget per learner (a DQN wants fewer parallel copies than a
    tabular learner); command-line overrides still win, as they are applied afterwards.
    """
    per_agent = base.pop("train_per_agent", None)
    if per_agent is None:
        return base
    if not isinstance(per_agent, DictConfig):
        raise ConfigError(
            f"config={preset}: train_per_agent must map learners to train sections, e.g. "
            "train_per_agent: {dqn: {envs: 16}}"
        )
    agent = base.get("agent", "central_q")
    for key, value in parse_overrides(overrides):
        if key == "agent":
            agent = value
    names = agent_names()
    unknown = [str(k) for k in per_agent if k not in names]
    if unknown:
        raise ConfigError(
            f"config={preset}: train_per_agent.{unknown[0]} is not a registered learner; "
            f"{_did_you_mean(unknown[0], names)}choose from {list(names)}"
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
    except InterpolationKeyError as exc:
        target = re.search(r"Interpolation key '(.+?)' not found", str(exc))
        missing = target.group(1) if target else "the key it names"
        raise ConfigError(
            f"cannot resolve {source}: {exc.full_key} refers to {missing}, which neither the "
            "config file nor the overrides give (an interpolation ${...} reads given keys "
            f"only; the defaults are filled in after it is resolved): give {missing} too, or "
            "write the value itself"
        ) from None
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


def _missing_keys(model: type[BaseModel], data: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys of ``model``'s fields (nested models and lists of them too) absent in ``data``.

    The same keys as those ``model.model_validate(data).model_dump()`` would add from defaults,
    found from the schema, so that it works on data that does not validate.
    """
    missing = []
    for name, annotation in _keys(model).items():
        key = f"{prefix}{name}"
        if name not in data:
            missing.append(key)
            continue
        sub = _sub_model(annotation)
        value = data[name]
        if sub is None:
            continue
        if isinstance(value, Mapping):
            missing += _missing_keys(_registered(sub, value), value, f"{key}.")
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, Mapping):
                    missing += _missing_keys(sub, item, f"{key}.{i}.")
    return missing


def missing_config_keys(data: Any) -> list[str]:
    """The dotted keys a run's saved config lacks, found from the schema before validating.

    A run's ``config.yaml`` holds every key of the schema with the chosen learner's section
    only (``agents.<agent>``); the other learners' sections are not expected.

    Args:
        data: The parsed file.

    Returns:
        The missing keys (``["config"]`` when ``data`` is not a mapping).
    """
    if not isinstance(data, Mapping):
        return ["config"]
    agent = data.get("agent")
    return [
        key
        for key in _missing_keys(Config, data)
        if not key.startswith("agents.")
        or key.startswith(f"agents.{agent}.")
        or key == f"agents.{agent}"
    ]


def validate_complete_config(data: Any, source: str) -> Config:
    """Validate a config that must be complete, such as a run's saved ``config.yaml``.

    A saved config holds every key (it is a full dump); one that lacks some was truncated or
    edited, and filling the gaps from defaults would silently change the run, or fail with a
    misleading message. So it is refused, naming the missing keys.

    Args:
        data: The parsed file (a nested dict).
        source: The file, for messages.

    Returns:
        The validated ``Config``.

    Raises:
        ConfigError: If ``data`` is not a mapping, lacks any key of the schema
            ("... is damaged or incomplete: missing keys a.b, c"), or fails validation.
    """
    if not isinstance(data, Mapping):
        kind = "empty" if data is None else f"a {type(data).__name__}, not a mapping"
        raise ConfigError(
            f"{source} is damaged or incomplete: it is {kind}; a run's config must be the "
            "complete config it was trained with: restore the file or start a new run"
        )
    missing = _missing_keys(Config, data)
    if missing:
        shown = ", ".join(missing[:12]) + (
            f" and {len(missing) - 12} more" if len(missing) > 12 else ""
        )
        raise ConfigError(
            f"{source} is damaged or incomplete: missing keys {shown}; a run's config must be "
            "the complete config it was trained with: restore the file or start a new run"
        )
    return validate_config(data, source=source)
