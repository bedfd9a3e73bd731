"""The presets: the YAML files of the preset folder, found without reading (or importing) much.

Torch-free, so that the programs' ``--help`` lists the presets quickly;
``deepnoma.config.loader`` reads and validates them.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DEFAULT_PRESET", "available_presets", "config_dir"]

DEFAULT_PRESET = "paper_2uav"
"""The preset a program uses when ``config=`` is not given: the paper's scenario."""


def config_dir() -> Path:
    """The preset folder: ``$DEEPNOMA_CONFIG_DIR`` if set, else where the presets ship.

    In an installed wheel the presets are the package data ``deepnoma/configs/``; in a
    checkout (imported from the source tree, or installed editable) they are ``configs/`` at
    the root of the checkout, beside ``deepnoma/``.
    """
    env = os.environ.get("DEEPNOMA_CONFIG_DIR")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]
    installed = package / "configs"
    return installed if installed.is_dir() else package.parent / "configs"


def available_presets(directory: str | Path | None = None) -> list[str]:
    """Names of the presets (YAML files) in the preset folder, sorted."""
    folder = Path(directory) if directory else config_dir()
    return sorted(p.stem for p in folder.glob("*.yaml"))
