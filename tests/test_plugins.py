"""Plugins: a learner in the user's own file, registered on import, used by train.py and sweeps."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deepnoma.errors import CliError
from deepnoma.plugins import ENV_VAR, load_plugins

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = (ROOT / "examples" / "plugin_learner.py").read_text()  # the README's example
TINY = [
    "config=tiny_2uav",
    "agent=plugin_q",
    "train.total_frames=2560",
    "train.envs=64",
    "train.steps_per_batch=20",
    "train.progress=false",
    "eval.draws=8",
]


def run(*args: str, plugins: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "DEEPNOMA_PLUGINS": plugins, "PYTHONHASHSEED": "0"}
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=240
    )


@pytest.fixture
def plugin(tmp_path: Path) -> Path:
    path = tmp_path / "my_learner.py"
    path.write_text(PLUGIN)
    return path


def test_a_plugin_learner_trains_through_train_py_and_is_listed_by_help(tmp_path, plugin):
    out = run("train.py", "--help", plugins="examples/plugin_learner.py")  # as in the README
    assert out.returncode == 0, out.stderr
    assert "plugin_q" in out.stdout
    out = run(
        "train.py",
        *TINY,
        "agents.plugin_q.alpha=0.25",
        "agents.plugin_q.note=from-a-plugin",
        f"run_dir={tmp_path / 'r'}",
        plugins=str(plugin),
    )
    assert out.returncode == 0, out.stderr[-2000:]
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["env_steps"] == 2560
    saved = (tmp_path / "r" / "config.yaml").read_text()
    assert "plugin_q:" in saved and "alpha: 0.25" in saved and "note: from-a-plugin" in saved
    # Without the plugin the learner is unknown: a clear error naming the registered ones.
    out = run("train.py", *TINY, f"run_dir={tmp_path / 'x'}", plugins="")
    assert out.returncode == 2 and "plugin_q" in out.stderr and "central_q" in out.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_sweep_jobs_load_the_plugin_in_their_own_processes(tmp_path, plugin):
    sweep = tmp_path / "sweep"
    out = run("train.py", "-m", *TINY, "seed=0,1", f"hydra.sweep.dir={sweep}", plugins=str(plugin))
    assert out.returncode == 0, out.stderr[-2000:]
    rows = json.loads((sweep / "summary.json").read_text())
    assert [r["status"] for r in rows] == ["finished", "finished"]


@pytest.mark.parametrize(
    ("plugins", "message"),
    [
        ("./no_such_file.py", "plugin file './no_such_file.py' does not exist"),
        ("no_such_module_xyz", "cannot import plugin 'no_such_module_xyz'"),
        ("{bad}", "failed while importing (ValueError: my plugin is broken)"),
    ],
)
def test_a_missing_or_broken_plugin_is_a_user_error_naming_it(
    tmp_path, monkeypatch, plugins, message
):
    bad = tmp_path / "bad.py"
    bad.write_text("raise ValueError('my plugin is broken')\n")
    monkeypatch.setenv(ENV_VAR, plugins.format(bad=bad))
    with pytest.raises(CliError) as err:
        load_plugins()
    assert message in str(err.value) and ENV_VAR in str(err.value)


def test_a_broken_plugin_exits_2_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("raise ValueError('my plugin is broken')\n")
    out = run("train.py", "--help", plugins=str(bad))
    assert out.returncode == 2
    assert "my plugin is broken" in out.stderr and "Traceback" not in out.stderr


def test_the_deep_plugin_of_the_readme_trains_a_fused_stack(tmp_path):
    # examples/plugin_deep_learner.py through train.py as the README runs it (a smaller budget).
    out = run(
        "train.py",
        "config=tiny_2uav",
        "agent=idqn_own",
        "train.seeds=2",
        "train.fuse_networks=true",
        "train.total_frames=2560",
        "train.envs=64",
        "train.steps_per_batch=20",
        "agents.idqn_own.learning_starts=640",
        "train.progress=false",
        "eval.draws=8",
        f"run_dir={tmp_path / 'stack'}",
        plugins="examples/plugin_deep_learner.py",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    for seed in (0, 1):
        metrics = json.loads((tmp_path / "stack" / f"s{seed}" / "metrics.json").read_text())
        assert metrics["agent"] == "idqn_own" and metrics["env_steps"] == 2560
