"""The docs run as written: every Python block of the README and the docs pages is executed.

Each ```` ```python ```` block of ``README.md`` and ``docs/**/*.md`` is one test, run in a fresh
module in an empty working folder, so a block must be complete on its own. Two comments before a
block change that: ``<!-- docs-test: slow -->`` marks it slow, ``<!-- docs-test: skip REASON -->``
leaves it out. Blocks titled with a file name (```` ```python title="x.py" ````) are plugin
files, which ``tests/test_extension_docs.py`` runs through the programs. The ``python train.py``
commands of the bash blocks are checked by ``tests/test_readme_commands.py``.

The generated reference pages (``docs/hooks/reference.py``) are checked here to hold every key
of every preset's config and the programs' help; ``mkdocs build --strict`` (in ``.ci/run``)
checks the site itself.
"""

from __future__ import annotations

import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [
    ROOT / "README.md",
    *sorted(p for p in (ROOT / "docs").rglob("*.md") if "hooks" not in p.relative_to(ROOT).parts),
]
_BLOCK = re.compile(r"(?:<!-- docs-test: (\w+)[^>]*-->\s*\n)?```python([^\n]*)\n(.*?)```", re.S)


def _blocks() -> list:
    found = []
    for page in PAGES:
        text = page.read_text()
        for match in _BLOCK.finditer(text):
            directive, info, code = match.groups()
            if "title=" in info or directive == "skip":
                continue
            line = text[: match.start(3)].count("\n") + 1
            marks = [pytest.mark.slow] if directive == "slow" else []
            name = f"{page.relative_to(ROOT)}:{line}"
            found.append(pytest.param(name, code, id=name, marks=marks))
            assert directive in (None, "slow"), f"{name}: unknown docs-test directive {directive}"
    return found


BLOCKS = _blocks()


def test_the_docs_have_python_blocks():
    pages = {b.values[0].split(":")[0] for b in BLOCKS}
    assert {"README.md", "docs/physics.md", "docs/envs.md", "docs/training.md"} <= pages


@pytest.mark.parametrize(("where", "code"), BLOCKS)
def test_a_python_block_runs(where, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    module = types.ModuleType(f"docs_block_{abs(hash(where))}")  # pydantic resolves names in it
    monkeypatch.setitem(sys.modules, module.__name__, module)
    exec(compile(code, where, "exec"), vars(module))


# ----------------------------------------------------------------------------- the reference


def _hook() -> types.ModuleType:
    path = ROOT / "docs" / "hooks" / "reference.py"
    spec = importlib.util.spec_from_file_location("docs_reference_hook", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _leaf_keys(tree: object, prefix: str = "") -> set[str]:
    if not isinstance(tree, dict) or not tree:
        return {prefix}
    return set().union(*(_leaf_keys(v, f"{prefix}.{k}" if prefix else k) for k, v in tree.items()))


def test_the_config_reference_names_every_key_of_every_preset():
    from deepnoma.config import available_presets, load_config
    from deepnoma.config.sections import agent_sections

    page = _hook().config_reference()
    classes = list(agent_sections().values())
    shared = [n for n, cls in agent_sections().items() if classes.count(cls) > 1]
    keys: set[str] = set()
    for preset in available_presets(ROOT / "configs"):
        keys |= _leaf_keys(load_config(preset).model_dump(mode="json"))
    missing = []
    for key in sorted(keys):
        name = key.split(".")[1] if key.startswith("agents.") else None
        written = key.replace(f"agents.{name}.", "agents.<learner>.") if name in shared else key
        if f"`{written}`" not in page and f"`{key}`" not in page:
            missing.append(key)
    assert not missing, missing
    for field in ("x", "y", "p"):
        assert f"`clusters[].{field}`" in page
    assert "| `agents.central_q`, `agents.decentral_q`, `agents.independent_q`" not in page
    assert "### `agents.central_q`, `agents.decentral_q`, `agents.independent_q`" in page


def test_the_config_reference_gives_types_defaults_bounds_and_docs():
    page = _hook().config_reference()
    row = "| `train.envs` | int | `256` | > 0 | Parallel env copies B. |"
    assert row in page
    assert "| `scenario.channel.path_loss_exponent` | float | `2` | > 0, ≤ 10 |" in page
    assert '| `eval.figure_width` | "single" \\| "double" \\| float | `"double"` |' in page
    for preset in ("paper_2uav", "n4_uav", "tiny_1uav"):
        assert f"| `{preset}` |" in page


def test_the_command_reference_holds_each_programs_help():
    from deepnoma.commands import evaluate, reproduce, train

    page = _hook().commands_reference()
    for text in (train.usage(), evaluate.__doc__, reproduce.__doc__):
        assert text is not None and text.strip() in page


# ----------------------------------------------------------------------------- the README


def test_the_readme_is_a_front_page_without_dated_entries():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "dated entries go to benchmarks/RESULTS.md"
    for page in ("docs/tutorial.md", "docs/extending.md", "docs/studies.md"):
        assert f"]({page})" in text, page
