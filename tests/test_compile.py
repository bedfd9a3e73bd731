"""``runtime.compile``: the env's per-slot physics through ``torch.compile``, against eager."""

import json

import pytest
import torch

from deepnoma.config import ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.training.trainer import Trainer

B = 16
TINY = [
    "agent=central_q",
    f"train.envs={B}",
    "train.steps_per_batch=10",
    "train.total_frames=1600",
    "train.eval_every=0",
    "train.progress=false",
    "eval.draws=8",
]


def step_both(preset: str, *extra: str, slots: int = 12, device: str = "cpu"):
    """The same action sequence through an eager and a compiled env; their step tensordicts."""
    cfg = load_config(preset, list(extra))
    eager = UavNomaEnv(cfg.scenario, batch_size=B, seed=3, keys="full", device=device)
    compiled = UavNomaEnv(cfg.scenario, batch_size=B, seed=3, keys="full", device=device)
    compiled.sim.compile_physics()
    assert compiled.sim.compile_seconds > 0
    policy = MaskedRandomPolicy(0, device=device)
    td_e, td_c = eager.reset(), compiled.reset()
    pairs = []
    for _ in range(slots):
        action = policy(td_e.clone()).get(("agents", "action"))
        out_e, td_e = eager.step_and_maybe_reset(td_e.set(("agents", "action"), action))
        out_c, td_c = compiled.step_and_maybe_reset(td_c.set(("agents", "action"), action.clone()))
        pairs.append((out_e.get("next"), out_c.get("next")))
    return pairs


def assert_agree(a, b) -> None:
    """Integers and flags exactly (cells, users, association, collisions), floats to rounding."""
    for key, x in a.items(include_nested=True, leaves_only=True):
        y = b.get(key)
        if x.is_floating_point():
            torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-5, msg=str(key))
        else:
            assert torch.equal(x, y), key


@pytest.mark.parametrize(
    "extra",
    [
        (),  # association by distance: physics.evaluate_served
        pytest.param(("scenario.channel.fading=rayleigh",), marks=pytest.mark.slow),
    ],
)
def test_compiled_physics_steps_as_eager_within_rounding(extra):
    for eager, compiled in step_both("tiny_2uav", *extra):
        assert_agree(eager, compiled)


def test_a_run_with_runtime_compile_reports_its_compile_time(tmp_path, capsys):
    metrics = Trainer(load_config("tiny_2uav", [*TINY, "runtime.compile=true"]), tmp_path).run()
    assert metrics["env_compile_time_s"] > 0
    assert json.loads((tmp_path / "metrics.json").read_text())["env_compile_time_s"] > 0
    assert "runtime.compile: the env's physics compiled in" in capsys.readouterr().out
    eager = Trainer(load_config("tiny_2uav", TINY), tmp_path / "eager").run()
    assert "env_compile_time_s" not in eager


def test_a_platform_that_cannot_compile_is_refused_before_a_run(tmp_path, monkeypatch):
    def cannot(fn, **kwargs):
        def fail(*args):
            raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found")

        return fail

    monkeypatch.setattr(torch, "compile", cannot)
    cfg = load_config("tiny_2uav", [*TINY, "runtime.compile=true"])
    with pytest.raises(ConfigError, match=r"runtime.compile=true.*No working C\+\+ compiler"):
        Trainer(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()  # nothing written
