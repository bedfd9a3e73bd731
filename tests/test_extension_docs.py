"""The extension page's learner, user model and channel model, run as the page shows them.

``docs/extending.md`` holds three complete plugin files (code blocks titled with their file
names) and the commands that run them together. These tests take both from the page itself, so
that the page and the code cannot drift: the end-to-end test writes the files into a folder,
runs the page's ``train.py`` and ``evaluate.py`` commands there (``DEEPNOMA_PLUGINS``, with a
small budget appended), and checks what each part did; a fast test checks the channel model's
gains in this process.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import types
from pathlib import Path

import pytest
import torch
import yaml

from deepnoma.physics import ChannelParams
from deepnoma.scenario import CHANNEL_MODELS, unregister_channel_model

ROOT = Path(__file__).resolve().parents[1]
PAGE = (ROOT / "docs" / "extending.md").read_text()
FILES = dict(re.findall(r'```python title="([\w.]+\.py)"\n(.*?)```', PAGE, re.S))
SMALL = {  # appended to the page's commands: a budget for a test
    "train.py": [
        "train.total_frames=40960",
        "train.envs=64",
        "train.steps_per_batch=20",
        "train.progress=false",
        "eval.draws=16",
    ],
    "evaluate.py": ["animation=false", "eval.draws=16"],
}


def test_the_page_holds_the_three_examples():
    assert set(FILES) == {"own_cell_q.py", "diagonal_users.py", "excess_loss_channel.py"}
    assert "class OwnCellQ(SeedLearner):" in FILES["own_cell_q.py"]


def _page_commands() -> list[tuple[dict[str, str], list[str]]]:
    """The last bash block's commands: their variable assignments and their arguments."""
    block = re.findall(r"```bash\n(.*?)```", PAGE, re.S)[-1]
    commands = []
    for line in block.replace("\\\n", " ").splitlines():
        words = shlex.split(line)
        env = dict(w.split("=", 1) for w in words if re.match(r"^[A-Z_]+=", w))
        commands.append((env, [w for w in words if not re.match(r"^[A-Z_]+=", w)]))
    return commands


def _run(env: dict[str, str], argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    assert argv[0] == "python" and argv[1] in SMALL, argv
    program = str(ROOT / argv[1])
    extra = [*SMALL[argv[1]], *(["out=report"] if argv[1] == "evaluate.py" else [])]
    return subprocess.run(
        [sys.executable, program, *argv[2:], *extra],
        cwd=cwd,
        env={**os.environ, **env, "PYTHONHASHSEED": "0"},
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_the_examples_train_and_evaluate_through_the_programs(tmp_path):
    for name, code in FILES.items():
        (tmp_path / name).write_text(code)
    (train_env, train_argv), (eval_env, eval_argv) = _page_commands()
    assert train_env["DEEPNOMA_PLUGINS"].split(",") == list(FILES)

    out = _run(train_env, train_argv, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / "runs" / "extended"
    metrics = json.loads((run / "metrics.json").read_text())
    assert (metrics["agent"], metrics["env_steps"]) == ("own_cell_q", 40960)
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["agents"] == {
        "own_cell_q": {
            "alpha": 0.1,
            "gamma": 0.9,
            "epsilon": {"start": 1.0, "end": 0.05, "decay_frames": 100000, "kind": "linear"},
        }
    }
    assert (saved["scenario"]["users"]["model"], saved["scenario"]["users"]["p"]) == (
        "diagonal",
        0.9,
    )
    assert saved["scenario"]["channel"]["model"] == "excess_loss"
    assert saved["scenario"]["channel"]["excess_loss_db"] == 3.0

    out = _run(eval_env, eval_argv, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((tmp_path / "report" / "results.json").read_text())
    rows = {r["method"]: r for r in results["rows"]}
    assert {"own_cell_q", "oracle_static", "oracle_vi"} <= set(rows)
    # The user model: the best fixed placement sits on the diagonal, states (k-1)*5 + k.
    diagonal = {(k - 1) * 5 + k for k in range(1, 6)}
    assert {int(s) for s in rows["oracle_static"]["final_states"].split(", ")} <= diagonal
    # The learner: far nearer the optimum than the random policy (0) is, on the same test.
    random = results["random_policy"]["steady_sum_rate"]
    best = rows["oracle_static"]["steady_sum_rate"]
    learned = rows["own_cell_q"]["steady_sum_rate"]
    assert (learned - random) / (best - random) > 0.8
    # The learner's discount (its section's gamma) gives it a value lost against V*.
    assert "value lost" in (tmp_path / "report" / "table.md").read_text()


def test_the_channel_example_is_free_space_less_its_excess_loss():
    module = types.ModuleType("excess_loss_channel")  # pydantic resolves names through it
    sys.modules[module.__name__] = module
    try:
        exec(
            compile(FILES["excess_loss_channel.py"], "excess_loss_channel.py", "exec"), vars(module)
        )
        model = CHANNEL_MODELS.get("excess_loss")(excess_loss_db=3.0)
    finally:
        unregister_channel_model("excess_loss")
        del sys.modules[module.__name__]
    d2 = torch.arange(50)
    free = ChannelParams().mean_gain(d2, torch.float64)
    gain = model.mean_gain(d2, torch.float64)
    assert torch.allclose(gain, free * 10**-0.3, rtol=1e-12, atol=0)
    assert bool((gain[1:] < gain[:-1]).all())  # falls with distance: the exact fast path applies
    assert model.mean_gain(d2).dtype == torch.float32
