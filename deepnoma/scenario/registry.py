"""Registries of the scenario's parts: a name in the config picks a registered class.

A scenario section (``scenario.users``, ``scenario.channel``) is a pydantic model whose ``model``
field names its kind. Each registry maps those names to the config classes, and its ``coerce``
is the before-validator of the section: a mapping is validated as the class its ``model`` names
(the registry's default when absent), so an unknown name fails with the registered names.

Adding a part is one class plus one line::

    @register_user_model
    class MyUsers(UserModel):
        model: Literal["my_users"] = "my_users"
        ...
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any, TypeVar

from pydantic import BaseModel

__all__ = [
    "CHANNEL_MODELS",
    "USER_MODELS",
    "Registry",
    "register_channel_model",
    "register_user_model",
    "unregister_channel_model",
    "unregister_user_model",
]

T = TypeVar("T", bound=type[BaseModel])


class Registry:
    """Config classes of one kind of scenario part, by the default of their ``model`` field.

    Args:
        what: The config key the registry serves, for messages (e.g. ``"scenario.users"``).
        default: The name used when a mapping gives no ``model``.
    """

    def __init__(self, what: str, default: str) -> None:
        self.what = what
        self.default = default
        self.base: type[BaseModel] | None = None
        """The class every registered one must derive from (set where it is defined)."""
        self._classes: dict[str, type[BaseModel]] = {}

    def register(self, cls: T) -> T:
        """Register a config class under its ``model`` default; returns the class (a decorator).

        Raises:
            TypeError: If the class does not derive from ``base``, has no ``model`` field with
                a string default, or the name is taken by another class.
        """
        if self.base is not None and not issubclass(cls, self.base):
            raise TypeError(
                f"{cls.__name__} must subclass {self.base.__name__} to be a {self.what} model"
            )
        field = getattr(cls, "model_fields", {}).get("model")
        name = getattr(field, "default", None)
        if not isinstance(name, str) or not name:
            raise TypeError(
                f"{cls.__name__} needs a field `model: Literal['<name>'] = '<name>'` naming it "
                f"in {self.what}.model"
            )
        old = self._classes.get(name)
        if old is not None and old is not cls and old.__qualname__ != cls.__qualname__:
            raise TypeError(f"{self.what}.model={name!r} is taken by {old.__name__}")
        self._classes[name] = cls
        return cls

    def unregister(self, name: str) -> None:
        """Remove the class registered as ``name`` (tests register models and clean up).

        Raises:
            ValueError: For the default model, which every config without ``model`` means.
        """
        if name == self.default:
            raise ValueError(f"{self.what}.model={name!r} is the default and stays registered")
        self._classes.pop(name, None)

    def names(self) -> list[str]:
        """The registered names, in registration order."""
        return list(self._classes)

    def get(self, name: str) -> type[BaseModel]:
        """The class registered as ``name``.

        Raises:
            ValueError: For an unknown name, listing the registered ones.
        """
        try:
            return self._classes[name]
        except KeyError:
            close = difflib.get_close_matches(str(name), self.names(), n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ValueError(
                f"model={name!r} is not a registered {self.what} model; {hint}registered: "
                f"{', '.join(self.names())} (a model of your own registers when its module is "
                "imported: from the command line, name it in DEEPNOMA_PLUGINS)"
            ) from None

    def coerce(self, value: Any) -> Any:
        """Before-validator: a mapping becomes an instance of the class its ``model`` names.

        Instances pass through (pydantic then checks their type); a plain string is short for
        ``{model: <string>}``.

        Raises:
            ValueError: For an unknown name.
            ValidationError: With every problem of the chosen class.
        """
        if isinstance(value, str):
            value = {"model": value}
        if not isinstance(value, Mapping):
            return value
        cls = self.get(value.get("model", self.default))
        # A ValidationError raised here keeps its errors, under this section's location
        # (``scenario.channel.tx_power_dbm``), as if the class were the field's own type.
        return cls.model_validate(dict(value))


USER_MODELS = Registry("scenario.users", default="static")
"""User models (``scenario.users.model``)."""

CHANNEL_MODELS = Registry("scenario.channel", default="free_space")
"""Channel models (``scenario.channel.model``)."""


def register_user_model(cls: T) -> T:
    """Register a user-model config class (a ``UserModelBase`` subclass); usable as a decorator."""
    return USER_MODELS.register(cls)


def register_channel_model(cls: T) -> T:
    """Register a channel-model config class (a ``physics.ChannelModel`` subclass); a decorator."""
    return CHANNEL_MODELS.register(cls)


def unregister_user_model(name: str) -> None:
    """Undo ``register_user_model`` for ``name`` (e.g. after a test)."""
    USER_MODELS.unregister(name)


def unregister_channel_model(name: str) -> None:
    """Undo ``register_channel_model`` for ``name`` (e.g. after a test)."""
    CHANNEL_MODELS.unregister(name)
