"""The README's "Extending deepnoma: user and channel models" example, run as written.

A user model defined here, in the test file, is one class plus one register line; it then
works through the normal config path: ``scenario.users.model=diagonal`` selects it, a learner
trains on it with the ``Trainer`` and the report evaluates the run against the oracles.
"""

from __future__ import annotations

from typing import Literal

import pytest
import torch
from pydantic import Field

from deepnoma.config import ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.scenario import UserModel, register_user_model, unregister_user_model

# --- the README example (there the class carries ``@register_user_model``) ---------------


class DiagonalUsers(UserModel):
    """Users along the grid's diagonal, cell (k, k) with probability ``p`` each slot."""

    model: Literal["diagonal"] = "diagonal"
    p: float = Field(0.9, gt=0.0, le=1.0)

    def probability_map(self, nx: int, ny: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """``[Nx, Ny]`` presence probability: ``p`` on the diagonal, 0 elsewhere."""
        pmap = torch.zeros(nx, ny, dtype=dtype)
        k = torch.arange(min(nx, ny))
        pmap[k, k] = self.p
        return pmap


# ------------------------------------------------------------------------------------------


@pytest.fixture(autouse=True)
def diagonal():
    """Register the example for each test, and remove it after (other tests list the names)."""
    register_user_model(DiagonalUsers)
    yield DiagonalUsers
    unregister_user_model("diagonal")


_TINY_RUN = [
    "scenario.users={model: diagonal, p: 0.9}",
    "agent=central_q",
    "train.total_frames=4000",
    "train.envs=20",
    "train.steps_per_batch=20",
    "train.progress=false",
    "train.eval_every=0",
    "train.checkpoint_every=100",
    "logger=csv",
    "eval.draws=8",
    "eval.slots=20",
    "eval.steady_slots=5",
]


def test_a_custom_user_model_is_selected_by_name_and_validated():
    cfg = load_config("tiny_2uav", _TINY_RUN)
    assert isinstance(cfg.scenario.users, DiagonalUsers)
    assert cfg.scenario.probability_map().diagonal().tolist() == [0.9] * 5
    env = UavNomaEnv(cfg.scenario, batch_size=2, seed=0)
    assert env.sim.user_cells.tolist() == [[k, k] for k in range(1, 6)]
    with pytest.raises(ConfigError, match=r"scenario\.users\.p = 1\.5"):
        load_config("tiny_2uav", ["scenario.users={model: diagonal, p: 1.5}"])


def test_a_learner_trains_on_a_custom_user_model_and_the_report_evaluates_it(tmp_path):
    from deepnoma.evaluation.report import evaluate_runs, summary_rows
    from deepnoma.training.trainer import Trainer

    cfg = load_config("tiny_2uav", _TINY_RUN)
    metrics = Trainer(cfg, tmp_path / "run").run()
    assert metrics["test_steady_sum_rate"] > 0
    report = evaluate_runs([tmp_path / "run"])
    assert {"central_q", "oracle_static", "oracle_vi"} <= set(report.methods)
    best = report.methods["oracle_static"].results[0].cells[-1]
    assert all(x == y for x, y in best.tolist())  # the best placement sits on the diagonal
    rows = {r["method"]: r for r in summary_rows(report)}
    assert rows["central_q"]["kind"] == "learner" and rows["oracle_vi"]["kind"] == "baseline"
    assert rows["central_q"]["steady_sum_rate"] > 0
    assert {"gap_oracle_static", "gap_oracle_vi"} <= set(rows["central_q"])
