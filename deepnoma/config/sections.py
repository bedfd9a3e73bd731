"""The learner sections of a config: which ``agents.<name>`` exist, and the class of each.

A learner's hyper-parameters are one section ``agents.<name>`` of the config, validated by the
learner's own config class. The sections are a registry rather than fields written into
``deepnoma.config.schema.AgentsConfig``, so that a learner defined anywhere (a module of the
package, a user's own, a test) brings its section with it: ``deepnoma.agents.register_agent``
registers it here. The registry sits in the config layer, below the learners, so that a config
validates without importing them; the built-in learners' sections are registered by
``deepnoma.config.schema``, next to their classes.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

__all__ = [
    "SequentialMode",
    "agent_names",
    "agent_sections",
    "register_agent_section",
    "sections_model",
    "unregister_agent_section",
]


class SequentialMode:
    """Capability of a learner section that can also run the textbook algorithm step by step.

    A section class that inherits it declares a field
    ``mode: Literal["batched", "sequential"] = "batched"``. In sequential mode a run has one env
    copy (``train.envs=1``, checked by the config) and one slot per collector batch, so the
    learner updates after every env step; in batched mode the copies advance
    ``train.steps_per_batch`` slots between updates. A section without this capability is
    always batched.
    """

    __slots__ = ()

    @property
    def sequential(self) -> bool:
        """True when ``mode`` is ``"sequential"``."""
        return self.mode == "sequential"  # type: ignore[attr-defined]


_SECTIONS: dict[str, type[BaseModel]] = {}
# The pydantic model with one field per registered section, rebuilt after the registry changes.
_model: type[BaseModel] | None = None

# What every section must be for a config to stay what the schema promises: unknown keys
# refused (with a did-you-mean), values never coerced from another type, and immutable.
_REQUIRED = {"extra": "forbid", "frozen": True, "strict": True}


def register_agent_section(name: str, config_class: type[BaseModel]) -> None:
    """Make ``agents.<name>`` a config section, validated by ``config_class``.

    Registering the same pair again does nothing. ``deepnoma.agents.register_agent`` calls this
    for each learner it registers; a section without a learner validates, but cannot train.

    Args:
        name: The section's key, the learner's ``name``: a Python identifier.
        config_class: A pydantic model declaring ``model_config = ConfigDict(extra="forbid",
            frozen=True, strict=True)`` whose fields all have defaults (a config that omits the
            section gets them).

    Raises:
        TypeError: If ``name`` is not an identifier, ``config_class`` is not such a model, or
            ``name`` is registered with another class.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise TypeError(f"config section name {name!r}: give a Python identifier, e.g. my_learner")
    what = getattr(config_class, "__qualname__", repr(config_class))
    if not (isinstance(config_class, type) and issubclass(config_class, BaseModel)):
        raise TypeError(f"agents.{name}: {what} is not a pydantic model (a BaseModel subclass)")
    taken = _SECTIONS.get(name)
    if taken is config_class:
        return
    if taken is not None:
        raise TypeError(
            f"config section agents.{name} is {taken.__qualname__}, not {what}: a name has one "
            "config class; use that class or another name"
        )
    settings = {key: config_class.model_config.get(key) for key in _REQUIRED}
    if settings != _REQUIRED:
        raise TypeError(
            f"agents.{name}: {what} must refuse unknown keys, be strict and frozen, like every "
            f"config section (it has {settings}): declare model_config = "
            'ConfigDict(extra="forbid", frozen=True, strict=True)'
        )
    try:
        config_class()
    except ValidationError as exc:
        missing = [".".join(map(str, e["loc"])) for e in exc.errors()]
        raise TypeError(
            f"agents.{name}: {what}() fails ({', '.join(missing)}): give every field a valid "
            "default, since a config that omits the section takes them"
        ) from None
    _SECTIONS[name] = config_class
    _changed()


def unregister_agent_section(name: str) -> None:
    """Remove the section ``agents.<name>`` (the inverse of ``register_agent_section``).

    Configs validated before keep their section; new ones refuse it as an unknown key.

    Raises:
        KeyError: If no section ``name`` is registered.
    """
    if name not in _SECTIONS:
        raise KeyError(f"no config section agents.{name} is registered")
    del _SECTIONS[name]
    _changed()


def agent_sections() -> Mapping[str, type[BaseModel]]:
    """Every registered section's config class by name, in registration order (read-only)."""
    return MappingProxyType(_SECTIONS)


def agent_names() -> tuple[str, ...]:
    """The registered sections' names, which are the values ``agent=`` accepts."""
    return tuple(_SECTIONS)


def sections_model() -> type[BaseModel]:
    """A frozen, strict pydantic model with one field per registered section.

    Each field defaults to its class's defaults, and unknown section names are refused:
    ``AgentsConfig`` validates its input with it, so the errors carry pydantic's key paths.
    """
    global _model
    if _model is None:
        # Any: a ``**`` dict is matched against create_model's ``__config__``, ``__doc__``, ...
        # keywords too, which no (type, default) pair fits.
        fields: dict[str, Any] = {
            name: (cls, Field(default_factory=cls)) for name, cls in _SECTIONS.items()
        }
        _model = create_model(
            "AgentsConfig",
            __config__=ConfigDict(extra="forbid", frozen=True, strict=True),
            **fields,
        )
    return _model


def _changed() -> None:
    global _model
    _model = None
