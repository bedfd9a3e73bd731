"""Every public module of deepnoma declares what it exports (``__all__``), and has it."""

import importlib
import pkgutil

import pytest

import deepnoma

MODULES = sorted(
    m.name
    for m in pkgutil.walk_packages(deepnoma.__path__, "deepnoma.")
    if not any(part.startswith("_") for part in m.name.split("."))
)


def test_the_modules_are_found():
    assert {"deepnoma.cli", "deepnoma.config.learners", "deepnoma.commands.train"} <= set(MODULES)


@pytest.mark.parametrize("name", ["deepnoma", *MODULES])
def test_a_public_module_declares_all_and_defines_every_name_of_it(name):
    module = importlib.import_module(name)
    exported = getattr(module, "__all__", None)
    assert isinstance(exported, list), f"{name} has no __all__ list"
    assert len(set(exported)) == len(exported), f"{name}.__all__ repeats a name"
    missing = [n for n in exported if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ names what it does not define: {missing}"


def test_the_torch_free_dtype_limits_are_torchs():
    import torch

    from deepnoma.config.learners import DTYPE_MAX

    assert DTYPE_MAX == {
        name: torch.finfo(getattr(torch, name)).max for name in ("float32", "float64")
    }
