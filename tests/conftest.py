"""Test-wide settings: one torch thread (docs/training.md) and a fixed hypothesis profile."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]

torch.set_num_threads(1)
settings.register_profile("deepnoma", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("deepnoma")


@pytest.fixture
def run_script():
    """Run one of the repository's scripts (train.py, evaluate.py, ...) in a subprocess."""

    def run(*args: str, cwd: Path | None = None, timeout: float = 300):
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        return subprocess.run(
            [sys.executable, *args],
            cwd=cwd or ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )

    return run


@pytest.fixture
def train_tiny(run_script):
    """Train ``agent`` on tiny_1uav through train.py; returns the run's metrics.json."""

    def run(agent: str, run_dir: Path, frames: int) -> dict:
        out = run_script(
            "train.py",
            "config=tiny_1uav",
            f"agent={agent}",
            f"train.total_frames={frames}",
            "train.progress=false",
            "eval.draws=8",
            f"run_dir={run_dir}",
            timeout=120,
        )
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads((run_dir / "metrics.json").read_text())

    return run
