"""mkdocs hook: the configuration and command reference pages, generated from the code.

``mkdocs build`` calls ``on_files``, which adds two pages that exist nowhere on disk:

* ``reference/config.md``: every key of a config, section by section, with its type, default,
  bounds and the docstring of its field (the ``Attributes:`` entries of the pydantic classes in
  ``deepnoma/config/schema.py``, ``deepnoma/physics.py`` and ``deepnoma/scenario/``), for every
  registered learner section, user model and channel model, and the presets of ``configs/``;
* ``reference/commands.md``: the ``--help`` texts of ``train.py``, ``evaluate.py`` and
  ``reproduce.py``.

Both are written from the classes and texts the programs themselves use, so they cannot drift
from the code. ``tests/test_docs.py`` imports this module and checks the pages hold every key.
"""

from __future__ import annotations

import inspect
import json
import re
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import annotated_types
from pydantic import BaseModel, TypeAdapter
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

ROOT = Path(__file__).resolve().parents[2]

# ----------------------------------------------------------------------------- docstrings


def attribute_docs(cls: type) -> dict[str, str]:
    """The ``Attributes:`` entries of ``cls`` and its bases' docstrings, by name (own first)."""
    docs: dict[str, str] = {}
    for klass in cls.__mro__:
        for name, text in _attributes_section(klass.__dict__.get("__doc__") or "").items():
            docs.setdefault(name, text)
    return docs


def _attributes_section(doc: str) -> dict[str, str]:
    lines = inspect.cleandoc(doc).splitlines()
    found: dict[str, str] = {}
    inside, current, indent = False, None, None
    for line in lines:
        if not inside:
            inside = line.strip() == "Attributes:"
            continue
        if line.strip() and not line.startswith(" "):
            break  # the next section
        entry = re.match(r"^(\s+)([A-Za-z_]\w*)(?: \([^)]*\))?: ?(.*)$", line)
        if entry and (indent is None or len(entry.group(1)) == indent):
            indent = len(entry.group(1))
            current = entry.group(2)
            found[current] = entry.group(3).strip()
        elif current is not None and line.strip():
            found[current] += " " + line.strip()
    return found


def summary(cls: type) -> str:
    """The first paragraph of a class's docstring, on one line."""
    doc = inspect.cleandoc(cls.__dict__.get("__doc__") or "")
    return " ".join(doc.split("\n\n", 1)[0].split())


# ----------------------------------------------------------------------------- types and values


def type_name(annotation: Any) -> str:
    """A short readable form of a field's annotation (``int``, ``"a" | "b"``, ``list[int]``)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return type_name(args[0])
    if origin is typing.Literal:
        return " | ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " | ".join("null" if a is type(None) else type_name(a) for a in args)
    if origin is not None:
        inner = ", ".join(type_name(a) for a in args)
        return f"{getattr(origin, '__name__', str(origin))}[{inner}]"
    if isinstance(annotation, type):
        return "float" if annotation is float else annotation.__name__
    return str(annotation).replace("typing.", "")


_BOUNDS = (
    (annotated_types.Gt, "gt", "> {}"),
    (annotated_types.Ge, "ge", "≥ {}"),
    (annotated_types.Lt, "lt", "< {}"),
    (annotated_types.Le, "le", "≤ {}"),
    (annotated_types.MinLen, "min_length", "length ≥ {}"),
    (annotated_types.MaxLen, "max_length", "length ≤ {}"),
)


def bounds(field: FieldInfo) -> str:
    """The field's numeric and length bounds, e.g. ``> 0, ≤ 1``."""
    found = []
    for meta in field.metadata:
        for kind, attr, text in _BOUNDS:
            if isinstance(meta, kind):
                found.append(text.format(_number(getattr(meta, attr))))
    return ", ".join(found)


def _number(value: Any) -> str:
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def default_of(field: FieldInfo) -> Any:
    """The field's default value (a default factory called)."""
    if field.default_factory is not None:
        return field.default_factory()  # type: ignore[call-arg]
    return field.default


def value_text(value: Any) -> str:
    """A default as it would be written in YAML (``null``, ``true``, ``[128, 128]``)."""
    if value is PydanticUndefined:
        return "required"
    if isinstance(value, float):
        return _number(value)
    return json.dumps(TypeAdapter(Any).dump_python(value, mode="json"))


def _default_cell(field: FieldInfo) -> str:
    text = value_text(default_of(field))
    return "required" if text == "required" else f"`{_cell(text)}`"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


# ----------------------------------------------------------------------------- the config page


def model_rows(model: type[BaseModel], prefix: str) -> Iterator[tuple[str, str, str, str, str]]:
    """``(key, type, default, bounds, doc)`` for every leaf key of ``model``, nested ones too."""
    docs = attribute_docs(model)
    for name, field in model.model_fields.items():
        key = f"{prefix}.{name}" if prefix else name
        nested = _nested_model(field.annotation)
        if nested is not None and field.default_factory is not None:
            default = default_of(field)
            if isinstance(default, nested) and type(default) is nested:
                yield from model_rows(nested, key)
                continue
        yield (
            f"`{key}`",
            _cell(type_name(field.annotation)),
            _default_cell(field),
            _cell(bounds(field)),
            _cell(docs.get(name, "")),
        )


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def table(rows: list[tuple[str, ...]]) -> str:
    """A Markdown table of key rows."""
    head = "| key | type | default | bounds | description |\n|---|---|---|---|---|\n"
    return head + "".join("| " + " | ".join(r) + " |\n" for r in rows)


def presets_table() -> str:
    """The presets of ``configs/``: name, UAVs, grid, default learner and the file's comment."""
    import yaml

    from deepnoma.config import available_presets, load_config

    rows = ["| preset | UAVs | grid | learner | what it is |", "|---|---|---|---|---|"]
    folder = ROOT / "configs"
    for name in available_presets(folder):
        path = folder / f"{name}.yaml"
        comment = []
        for line in path.read_text().splitlines():
            if not line.startswith("#"):
                break
            comment.append(line.lstrip("# ").strip())
        yaml.safe_load(path.read_text())  # the file parses
        cfg = load_config(name, config_dir=folder)
        s = cfg.scenario
        rows.append(
            f"| `{name}` | {s.n_uavs} | {s.grid.nx}x{s.grid.ny} | `{cfg.agent}` | "
            f"{_cell(' '.join(comment))} |"
        )
    return "\n".join(rows) + "\n"


def config_reference() -> str:
    """The whole ``reference/config.md`` page."""
    from deepnoma.config.schema import Config, ScenarioConfig
    from deepnoma.config.sections import agent_sections
    from deepnoma.scenario import CHANNEL_MODELS, USER_MODELS, Cluster

    out = [
        "# Configuration reference\n",
        "<!-- Generated by docs/hooks/reference.py from the config schema at build time; "
        "do not edit. -->\n",
        "Every key a config holds, as the schema (`deepnoma/config/schema.py`) and the "
        "registered sections define it. A key is set in a preset or YAML file, or on the command "
        "line as `key.sub=value` (OmegaConf/Hydra dotlist syntax). Unknown keys, wrong types "
        "and values outside the bounds are refused before anything runs, naming the key. "
        "Counts (`int` keys) also take a float that is a whole number, so "
        "`train.total_frames=2e7` works; every float must be finite.\n",
        "## Presets\n",
        "`config=NAME` picks a preset from `configs/` (shipped in the wheel as "
        "`deepnoma/configs/`, or from `$DEEPNOMA_CONFIG_DIR`); `config=path/to/my.yaml` "
        "takes a file of your own. A preset may also give per-learner training budgets under "
        "`train_per_agent.<learner>` (merged into `train` when that learner is chosen; "
        "command-line overrides still win).\n",
        presets_table(),
        "## Top level\n",
    ]
    nested = ("scenario", "agents", "train", "eval", "runtime", "debug", "logger")
    top = [r for r in model_rows(Config, "") if r[0].strip("`").split(".")[0] not in nested]
    out.append(table(top))
    out.append(
        "\nOn the command line `logger=csv` is short for `logger.backend=csv`; `agent=` takes "
        f"any registered learner: {', '.join(f'`{n}`' for n in agent_sections())}.\n"
    )
    out.append(f"## `scenario`\n\n{summary(ScenarioConfig)}\n")
    rows = model_rows(ScenarioConfig, "scenario")
    out.append(
        table([r for r in rows if not r[0].startswith(("`scenario.channel", "`scenario.users"))])
    )
    out.append(
        "\n## `scenario.users`\n\nThe user model, picked by `scenario.users.model` among the "
        f"registered ones ({', '.join(f'`{n}`' for n in USER_MODELS.names())}; default "
        f"`{USER_MODELS.default}`). A plain string is short for `{{model: NAME}}`. A config "
        "that gives no `users` gets the paper's two static clusters: "
        f"`{value_text(default_of(ScenarioConfig.model_fields['users']))}`.\n"
    )
    for model_name in USER_MODELS.names():
        cls = USER_MODELS.get(model_name)
        out.append(f"### `model: {model_name}` ({cls.__name__})\n\n{summary(cls)}\n")
        out.append(table(list(model_rows(cls, "scenario.users"))))
    out.append(f"\n### A cluster (`scenario.users.clusters[]`)\n\n{summary(Cluster)}\n")
    out.append(table(list(model_rows(Cluster, "clusters[]"))))
    out.append(
        "\n## `scenario.channel`\n\nThe channel model, picked by `scenario.channel.model` "
        f"among the registered ones ({', '.join(f'`{n}`' for n in CHANNEL_MODELS.names())}; "
        f"default `{CHANNEL_MODELS.default}`).\n"
    )
    for model_name in CHANNEL_MODELS.names():
        cls = CHANNEL_MODELS.get(model_name)
        out.append(f"### `model: {model_name}` ({cls.__name__})\n\n{summary(cls)}\n")
        out.append(table(list(model_rows(cls, "scenario.channel"))))
    out.append(
        "\n## `agents`\n\nOne section per registered learner, `agents.<name>`; a config that "
        "omits a section takes its defaults, and only the chosen learner's section is saved "
        "with a run.\n"
    )
    by_class: dict[type, list[str]] = {}
    for name, cls in agent_sections().items():
        by_class.setdefault(cls, []).append(name)
    for cls, names in by_class.items():
        heading = ", ".join(f"`agents.{n}`" for n in names)
        prefix = f"agents.{names[0]}" if len(names) == 1 else "agents.<learner>"
        out.append(f"### {heading} ({cls.__name__})\n\n{summary(cls)}\n")
        if len(names) > 1:
            out.append(f"The same keys for each of {', '.join(f'`{n}`' for n in names)}.\n")
        out.append(table(list(model_rows(cls, prefix))))
    for name in ("train", "eval", "runtime", "debug", "logger"):
        model = Config.model_fields[name].annotation
        out.append(f"\n## `{name}`\n\n{summary(model)}\n")
        out.append(table(list(model_rows(model, name))))
    return "\n".join(out)


# ----------------------------------------------------------------------------- the commands page


def commands_reference() -> str:
    """The whole ``reference/commands.md`` page: each program's ``--help`` text."""
    from deepnoma.commands import evaluate, reproduce, train

    programs = (
        ("train.py", "deepnoma-train", train.usage()),
        ("evaluate.py", "deepnoma-evaluate", evaluate.__doc__ or ""),
        ("reproduce.py", "deepnoma-reproduce", reproduce.__doc__ or ""),
    )
    out = [
        "# Command reference\n",
        "<!-- Generated by docs/hooks/reference.py from the programs' help texts at build "
        "time; do not edit. -->\n",
        "The three programs, as `python <program> --help` prints them. From a checkout they are "
        "`python train.py`, `python evaluate.py` and `python reproduce.py`; an installed "
        "package also has them as `deepnoma-train`, `deepnoma-evaluate` and "
        "`deepnoma-reproduce`. Every config key of the [configuration reference](config.md) "
        "is an argument of `train.py` as `key.sub=value`.\n",
    ]
    for program, script, text in programs:
        out.append(f"## `{program}` (`{script}`)\n\n```text\n{text.strip()}\n```\n")
    return "\n".join(out)


# ----------------------------------------------------------------------------- the hook


def on_files(files: Any, config: Any) -> Any:
    """Add the generated reference pages to the site's files."""
    from mkdocs.structure.files import File

    for path, content in (
        ("reference/config.md", config_reference()),
        ("reference/commands.md", commands_reference()),
    ):
        files.append(File.generated(config, path, content=content))
    return files
