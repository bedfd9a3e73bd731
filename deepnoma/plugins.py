"""Plugins: your own modules that register learners, user models or channel models.

A plugin is a Python module that, when imported, calls deepnoma's registration functions
(``deepnoma.agents.register_agent`` and the scenario parts' registries). The command-line
programs (``train.py``, ``evaluate.py``, ``reproduce.py``, their ``deepnoma-*`` scripts and every
sweep job) import the plugins before they read a config, from two places:

* the ``DEEPNOMA_PLUGINS`` environment variable: a comma-separated list of module names
  (importable from ``sys.path``, e.g. ``mylab.learners``) or paths of ``.py`` files, e.g.
  ``DEEPNOMA_PLUGINS=./my_learner.py python train.py agent=my_learner``; sweep jobs inherit it
  (joblib and submitit_local start them from this process; SLURM exports the environment);
* the ``deepnoma.plugins`` entry-point group of installed packages, so that a package can ship
  learners that ``pip install`` makes available::

      [project.entry-points."deepnoma.plugins"]
      mylab = "mylab.learners"
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

from deepnoma.errors import CliError

__all__ = ["ENTRY_POINT_GROUP", "ENV_VAR", "load_plugins"]

ENV_VAR = "DEEPNOMA_PLUGINS"
"""Environment variable naming plugin modules or ``.py`` files, comma-separated."""

ENTRY_POINT_GROUP = "deepnoma.plugins"
"""Entry-point group whose values are plugin modules of installed packages."""

_LOADED: dict[str, ModuleType] = {}


def _import_file(path: Path) -> ModuleType:
    # A unique, stable module name per file, so that two plugins named alike do not collide
    # and a second call imports nothing again.
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:10]
    name = f"deepnoma_plugin_{path.stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path} as a module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def _load(spec: str, source: str) -> ModuleType:
    path = Path(spec).expanduser()
    try:
        if spec.endswith(".py") or os.sep in spec:
            if not path.is_file():
                raise CliError(
                    f"{source}: plugin file {spec!r} does not exist; give the path of a .py "
                    "file or an importable module name"
                )
            return _import_file(path.resolve())
        return importlib.import_module(spec)
    except CliError:
        raise
    except ModuleNotFoundError as exc:
        raise CliError(
            f"{source}: cannot import plugin {spec!r} ({exc}); install it, add its folder to "
            "PYTHONPATH, or give the path of its .py file"
        ) from None
    except Exception as exc:  # a plugin's own error, reported with its origin
        raise CliError(
            f"{source}: plugin {spec!r} failed while importing ({type(exc).__name__}: {exc})"
        ) from None


def load_plugins() -> list[str]:
    """Import every plugin named by ``DEEPNOMA_PLUGINS`` and the ``deepnoma.plugins`` group.

    Each plugin is imported once per process, whatever the number of calls.

    Returns:
        The plugins now loaded (module names or file paths), in load order.

    Raises:
        CliError: If a plugin cannot be found or raises while importing (the command-line
            programs exit 2 with the message, naming the plugin and its source).
    """
    wanted: list[tuple[str, str]] = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        wanted.append((ep.value, f"entry point {ep.name!r} of group {ENTRY_POINT_GROUP}"))
    for spec in os.environ.get(ENV_VAR, "").split(","):
        if spec.strip():
            wanted.append((spec.strip(), f"{ENV_VAR}={os.environ[ENV_VAR]!r}"))
    for spec, source in wanted:
        if spec not in _LOADED:
            _LOADED[spec] = _load(spec, source)
    return list(_LOADED)
