"""deepnoma's layers, and a check that every import between its modules points down.

``LAYERS`` below is the one statement of the architecture. The check parses the source (nothing
is imported) and counts every import: module-level, inside functions (where a lazy import hides
a circle) and under ``TYPE_CHECKING`` (a type-only upward import is still an upward dependency).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "deepnoma"

# Lowest layer first. A module may import its own group and the groups of lower layers; groups
# that share a layer are peers and import neither each other nor anything above. A group is a
# tuple of module names, each standing for itself and its submodules; a module belongs to the
# group of its longest matching name (so ``deepnoma.training.run_dir`` is in "runs", the rest of
# ``deepnoma.training`` in "training"). Every module of the package must belong to a group.
LAYERS: tuple[dict[str, tuple[str, ...]], ...] = (
    # Leaves: the physics (every reward), the grid geometry, the error types, the masked random
    # policy, the statistics (on scipy: the report's and the Monte Carlo targets' intervals)
    # and the package itself. They know nothing of configs, envs or runs.
    {
        "physics": ("deepnoma.physics", "deepnoma.grid"),
        "errors": ("deepnoma.errors",),
        "stats": ("deepnoma.stats",),
        "policies": ("deepnoma.policies",),
        "package": ("deepnoma",),
        "progress": ("deepnoma.progress",),
    },
    # The scenario's parts: user and channel models (config classes and their batched parts)
    # and their registries, above the physics they call and below the config that names them.
    # Beside them, the action rule and the joint numbering of actions and states, which the
    # envs, the learners and the oracles share (over the grid and the error types).
    {"scenario": ("deepnoma.scenario",), "actions": ("deepnoma.actions",)},
    # Typed configs and presets, and pure functions of a config (threads and devices, schedules).
    # Beside them, the plugins every program imports before it reads a config (a peer: it knows
    # no config, only which modules to import).
    # Beside them too, the compiled one-copy schedule of the physics and of the tabular updates
    # (numba), which the envs' one-copy faces and the tabular learners' compiled loops call.
    {
        "config": ("deepnoma.config", "deepnoma.runtime", "deepnoma.schedules"),
        "plugins": ("deepnoma.plugins",),
        "compiled": ("deepnoma.compiled",),
    },
    # What a run leaves on disk: the run folder and its checkpoint files, known to training,
    # evaluation and sweeps alike.
    {"runs": ("deepnoma.training.run_dir", "deepnoma.training.checkpoint")},
    # The batched simulator and its faces (TorchRL, Gymnasium, PettingZoo).
    {"envs": ("deepnoma.envs",)},
    # The non-learning references: exact values (value iteration, policy evaluation and the
    # exact objectives of chapters 9-11, which are pure functions of the model), placements.
    {"oracles": ("deepnoma.oracles", "deepnoma.approx.objectives")},
    # Function approximation: features, the learning rules, and the exact targets a prediction
    # learner is scored against (which the oracles compute).
    {"approx": ("deepnoma.approx",)},
    # The learners: above the references, since a prediction learner measures itself exactly.
    {"agents": ("deepnoma.agents",)},
    # The paper's test (common user draws, greedy rollouts), shared by training and evaluation.
    {"test_scenario": ("deepnoma.test_scenario",)},
    # The training loop and the evaluation of finished runs: peers, so evaluating a run never
    # needs the trainer.
    {"training": ("deepnoma.training",), "evaluation": ("deepnoma.evaluation",)},
    # Seeds-by-configs sweeps over the trainer, and Hydra's config folder they run from.
    {"sweep": ("deepnoma.sweep", "deepnoma.hydra_conf")},
    # The command-line programs and their shared argument handling.
    {
        "commands": (
            "deepnoma.commands",
            "deepnoma.cli",
            "deepnoma.completion",
            "deepnoma.random_rollout",
        )
    },
)

# The leaves that hold the model itself import nothing of deepnoma but each other.
LEAVES: dict[str, frozenset[str]] = {
    "deepnoma.physics": frozenset({"deepnoma.grid"}),
    "deepnoma.grid": frozenset({"deepnoma.physics"}),
}


@dataclass(frozen=True)
class Import:
    """One import of a deepnoma module by another.

    Attributes:
        source: The importing module.
        target: The imported module (a submodule when ``from pkg import sub`` names one).
        where: ``path:line`` of the import statement.
        implicit: True for a package ``__init__`` that Python runs because a submodule of it was
            imported from outside the package.
    """

    source: str
    target: str
    where: str
    implicit: bool = False

    def __str__(self) -> str:
        how = " (its package __init__, run by that import)" if self.implicit else ""
        return f"{self.where}: {self.source} imports {self.target}{how}"


def module_files(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Every module of the package by dotted name (a package is its ``__init__.py``)."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _ancestors(module: str) -> list[str]:
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def parse_imports(
    sources: dict[str, str], packages: set[str], package: str = PACKAGE
) -> dict[str, list[Import]]:
    """The deepnoma imports of every module, explicit and implicit, from source text.

    Args:
        sources: Module name to its source text.
        packages: The names in ``sources`` that are packages (their ``__init__``).
        package: The top-level package; imports of anything else are ignored.

    Returns:
        Module name to its imports of modules in ``sources``, explicit ones in source order,
        then the package ``__init__`` files that Python runs on the way to a submodule outside
        the importer's own packages (each target once, at its first import).
    """
    known = set(sources)
    out: dict[str, list[Import]] = {}
    for name, text in sources.items():
        path = name.replace(".", "/") + ("/__init__.py" if name in packages else ".py")
        here = name if name in packages else name.rpartition(".")[0]
        found: list[Import] = []
        for node in ast.walk(ast.parse(text, filename=path)):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                # `from pkg import sub` imports the submodule; `from mod import name` the module.
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names
                ]
            for target in targets:
                if target == package or target.startswith(package + "."):
                    while target not in known and "." in target:  # `import pkg.mod.attr`
                        target = target.rpartition(".")[0]
                    found.append(Import(name, target, f"{path}:{node.lineno}"))
        found.sort(key=lambda imp: int(imp.where.rpartition(":")[2]))
        inside = set(_ancestors(name)) | {name}
        implicit = []
        for imp in found:
            for pkg in _ancestors(imp.target):
                if pkg not in inside and pkg in known:
                    implicit.append(Import(name, pkg, imp.where, implicit=True))
        seen = {name}
        out[name] = []
        for imp in found + implicit:
            if imp.target not in seen:
                seen.add(imp.target)
                out[name].append(imp)
    return out


def package_imports() -> dict[str, list[Import]]:
    """``parse_imports`` over the deepnoma package on disk."""
    files = module_files()
    packages = {name for name, path in files.items() if path.name == "__init__.py"}
    return parse_imports({name: path.read_text() for name, path in files.items()}, packages)


def _circular_groups(graph: dict[str, list[Import]]) -> list[set[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for imp in graph.get(node, []):
            if imp.target not in index:
                visit(imp.target)
                low[node] = min(low[node], low[imp.target])
            elif imp.target in stack:
                low[node] = min(low[node], index[imp.target])
        if low[node] == index[node]:
            group = set(stack[stack.index(node) :])
            del stack[stack.index(node) :]
            if len(group) > 1:
                groups.append(group)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def _shortest_circle(graph: dict[str, list[Import]], group: set[str]) -> list[Import]:
    """The shortest circle through the group's first module, breadth-first inside the group."""
    start = min(group)
    paths: dict[str, list[Import]] = {start: []}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for imp in graph.get(node, []):
                if imp.target == start:
                    return paths[node] + [imp]
                if imp.target in group and imp.target not in paths:
                    paths[imp.target] = paths[node] + [imp]
                    nxt.append(imp.target)
        frontier = nxt
    raise AssertionError(f"{sorted(group)} is strongly connected, so it has a circle")


def find_cycles(graph: dict[str, list[Import]]) -> list[list[Import]]:
    """One import circle per group of modules that import each other in a circle.

    Returns:
        One circle per strongly connected group, as the list of its imports; empty when the
        graph has none.
    """
    return [_shortest_circle(graph, group) for group in _circular_groups(graph)]


def group_of(module: str, layers: tuple[dict[str, tuple[str, ...]], ...] = LAYERS) -> str | None:
    """The group a module belongs to (its longest matching name), or None if none matches."""
    best, best_len = None, -1
    for layer in layers:
        for group, names in layer.items():
            for name in names:
                # The top-level package stands for itself only, or it would swallow every module.
                matches = module == name or (name != PACKAGE and module.startswith(name + "."))
                if matches and len(name) > best_len:
                    best, best_len = group, len(name)
    return best


def rank_of(group: str, layers: tuple[dict[str, tuple[str, ...]], ...] = LAYERS) -> int:
    """The layer (0 lowest) of a group."""
    return next(i for i, layer in enumerate(layers) if group in layer)


def upward_imports(
    graph: dict[str, list[Import]],
    layers: tuple[dict[str, tuple[str, ...]], ...] = LAYERS,
) -> list[str]:
    """Every import of a higher layer or of a peer group, as readable lines.

    An implicit import of a package ``__init__`` that itself imports nothing of deepnoma loads
    nothing, so it is not counted.
    """
    bad = []
    for source, imports in sorted(graph.items()):
        src_group = group_of(source, layers)
        for imp in imports:
            if imp.implicit and not graph.get(imp.target):
                continue
            dst_group = group_of(imp.target, layers)
            if src_group is None or dst_group is None or src_group == dst_group:
                continue
            src_rank, dst_rank = rank_of(src_group, layers), rank_of(dst_group, layers)
            if dst_rank > src_rank:
                why = f"layer {dst_rank} ({dst_group}) is above layer {src_rank} ({src_group})"
            elif dst_rank == src_rank:
                why = f"{dst_group} and {src_group} are peers in layer {src_rank}"
            else:
                continue
            bad.append(f"{imp}: {why}")
    return bad


@pytest.fixture(scope="module")
def graph() -> dict[str, list[Import]]:
    return package_imports()


def test_no_import_cycle(graph):
    cycles = find_cycles(graph)
    lines = ["\n  ".join(["import circle:", *map(str, cycle)]) for cycle in cycles]
    assert not cycles, "\n".join(lines)


def test_physics_and_grid_are_leaves(graph):
    for leaf, allowed in LEAVES.items():
        extra = [str(imp) for imp in graph[leaf] if imp.target not in allowed]
        assert not extra, f"{leaf} must import nothing of deepnoma:\n" + "\n".join(extra)


def test_every_import_points_down(graph):
    bad = upward_imports(graph)
    assert not bad, "imports against LAYERS (tests/test_layers.py):\n" + "\n".join(bad)


def test_every_module_has_one_layer_and_every_name_a_module(graph):
    unplaced = sorted(m for m in graph if group_of(m) is None)
    assert not unplaced, f"modules missing from LAYERS: {unplaced}"
    names = [name for layer in LAYERS for names in layer.values() for name in names]
    assert len(names) == len(set(names)), "a name is listed twice in LAYERS"
    stale = sorted(set(names) - set(graph))
    assert not stale, f"LAYERS names modules that do not exist: {stale}"
    groups = [group for layer in LAYERS for group in layer]
    assert len(groups) == len(set(groups)), "a group name is used twice in LAYERS"


def test_the_test_scenario_sits_below_training_and_evaluation():
    scenario = rank_of(group_of("deepnoma.test_scenario"))
    assert scenario < rank_of(group_of("deepnoma.training.trainer"))
    assert scenario < rank_of(group_of("deepnoma.evaluation.report"))
    assert group_of("deepnoma.training.run_dir") == "runs"


# The checks themselves, on made-up packages: each must catch what it is for.


def _fake(sources: dict[str, str], packages: set[str] = frozenset()) -> dict[str, list[Import]]:
    return parse_imports(sources, set(packages))


def test_parse_finds_function_level_relative_and_submodule_imports():
    graph = _fake(
        {
            "deepnoma": "",
            "deepnoma.a": "def f():\n    from deepnoma.b import x\n",
            "deepnoma.b": "import os\nfrom . import c\n",
            "deepnoma.c": "import deepnoma.a.attr\n",
            "deepnoma.p": "",
            "deepnoma.p.q": "from deepnoma.p import q\nfrom deepnoma.b import thing\n",
        },
        {"deepnoma", "deepnoma.p"},
    )
    assert [(i.target, i.where) for i in graph["deepnoma.a"]] == [("deepnoma.b", "deepnoma/a.py:2")]
    assert [i.target for i in graph["deepnoma.b"]] == ["deepnoma.c"]
    assert [i.target for i in graph["deepnoma.c"]] == ["deepnoma.a"]
    assert [i.target for i in graph["deepnoma.p.q"]] == ["deepnoma.b"]


def test_parse_adds_the_package_init_run_on_the_way_to_a_submodule():
    graph = _fake(
        {
            "deepnoma.p": "from deepnoma.p import q\n",
            "deepnoma.p.q": "",
            "deepnoma.r": "from deepnoma.p.q import x\n",
        },
        {"deepnoma.p"},
    )
    assert [(i.target, i.implicit) for i in graph["deepnoma.r"]] == [
        ("deepnoma.p.q", False),
        ("deepnoma.p", True),
    ]
    # Inside the package its own __init__ is already running: no implicit import.
    assert graph["deepnoma.p.q"] == []


def test_find_cycles_reports_a_lazy_circle_and_passes_a_chain():
    circle = _fake(
        {
            "deepnoma.a": "from deepnoma import b\n",
            "deepnoma.b": "def f():\n    import deepnoma.c\n",
            "deepnoma.c": "from deepnoma.a import x\n",
            "deepnoma.d": "from deepnoma.a import x\n",
        }
    )
    (cycle,) = find_cycles(circle)
    assert [(i.source, i.target) for i in cycle] == [
        ("deepnoma.a", "deepnoma.b"),
        ("deepnoma.b", "deepnoma.c"),
        ("deepnoma.c", "deepnoma.a"),
    ]
    assert "deepnoma/b.py:2: deepnoma.b imports deepnoma.c" in str(cycle[1])
    chain = _fake({"deepnoma.a": "import deepnoma.b\n", "deepnoma.b": "import deepnoma.c\n"})
    assert find_cycles(chain | {"deepnoma.c": []}) == []


def test_upward_imports_flags_higher_layers_and_peers_only():
    layers = ({"low": ("deepnoma.low",)}, {"x": ("deepnoma.x",), "y": ("deepnoma.y",)})
    graph = _fake(
        {
            "deepnoma.low": "from deepnoma.x import f\n",
            "deepnoma.x": "import deepnoma.low\nimport deepnoma.y\n",
            "deepnoma.y": "import deepnoma.low\n",
        }
    )
    assert upward_imports(graph, layers) == [
        "deepnoma/low.py:1: deepnoma.low imports deepnoma.x: layer 1 (x) is above layer 0 (low)",
        "deepnoma/x.py:2: deepnoma.x imports deepnoma.y: y and x are peers in layer 1",
    ]


def test_an_empty_package_init_is_transparent_but_a_loaded_one_counts():
    layers = (
        {"runs": ("deepnoma.t.store",)},
        {"train": ("deepnoma.t",), "evaluate": ("deepnoma.e",)},
    )
    sources = {"deepnoma.t.store": "", "deepnoma.e": "from deepnoma.t.store import RunDir\n"}
    empty = _fake({**sources, "deepnoma.t": '"""Training."""\n'}, {"deepnoma.t"})
    assert upward_imports(empty, layers) == []
    loaded = _fake(
        {**sources, "deepnoma.t": "from deepnoma.t.store import RunDir\n"}, {"deepnoma.t"}
    )
    (line,) = upward_imports(loaded, layers)
    assert "deepnoma.e imports deepnoma.t (its package __init__" in line
    assert "train and evaluate are peers" in line
