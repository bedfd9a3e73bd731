"""The CUDA path: env and every learner on ``runtime.device=cuda``, checked against the CPU.

Marked ``gpu`` and skipped without a CUDA device, so the default suite stays CPU-only;
``bash benchmarks/gpu_check.sh`` runs these tests and the GPU benchmarks on a machine with one.
What can be equal across devices is: the per-copy user draws and random starts (integer
hashes, device-independent by construction), hence cells, users and collisions of a replayed
action sequence; rewards and learned values agree to float tolerance (GPU ``log2`` and
reductions round differently). Generator streams (``torch.rand`` on a CUDA generator) differ
from the CPU's, so whole training runs are compared by what they learn, not bit for bit.
"""

from __future__ import annotations

import json

import pytest
import torch

from deepnoma.agents import AGENTS, make_agent
from deepnoma.config import load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.oracles.value_iteration import oracle_vi
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.training.trainer import Trainer

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]
FAST = ["train.progress=false", "train.eval_every=0", "train.checkpoint_every=1000"]


@pytest.mark.parametrize("preset", ["paper_2uav", "n4_uav"])
def test_per_copy_env_on_cuda_replays_the_cpu_env(preset):
    envs = {
        dev: UavNomaEnv(preset, batch_size=512, seed=3, seeding="per_copy", device=dev)
        for dev in ("cpu", "cuda")
    }
    tds = {dev: env.reset() for dev, env in envs.items()}
    policy = MaskedRandomPolicy(0)
    for _ in range(120):
        action = policy(tds["cpu"].clone())["agents", "action"]
        outs = {}
        for dev, env in envs.items():
            td = tds[dev].clone()
            td["agents", "action"] = action.to(dev)
            outs[dev], tds[dev] = env.step_and_maybe_reset(td)
        cpu, gpu = outs["cpu"]["next"], outs["cuda"]["next"].cpu()
        for key in (("agents", "info", "cell_index"), "collision", "done"):
            assert torch.equal(cpu[key], gpu[key]), key
        torch.testing.assert_close(cpu["reward"], gpu["reward"], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(cpu["sum_rate"], gpu["sum_rate"], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_every_learner_updates_on_cuda_as_on_the_cpu(name):
    """One CPU-collected batch, fed to a CPU and a CUDA learner built with the same seed."""
    cfg = load_config("tiny_2uav", [f"agent={name}"])
    env = UavNomaEnv(cfg.scenario, batch_size=64, seed=1, keys="lean")
    td = env.reset()
    policy = MaskedRandomPolicy(0)
    steps = []
    for _ in range(20):
        td = policy(td)
        out, td = env.step_and_maybe_reset(td)
        steps.append(out)
    batch = torch.stack(steps, dim=1)  # [B, T]
    learners = {}
    for dev in ("cpu", "cuda"):
        sim = UavNomaEnv(cfg.scenario, batch_size=64, seed=1, device=dev).sim
        agent = make_agent(cfg, sim, seed=2)
        agent.set_progress(0)
        for _ in range(3):
            agent.update(batch.to(dev))
        learners[dev] = agent
    assert learners["cuda"].nonfinite() is None
    learned = {dev: _learned(agent) for dev, agent in learners.items()}
    assert learned["cpu"]
    for key, value in learned["cpu"].items():
        torch.testing.assert_close(learned["cuda"][key].cpu(), value, rtol=1e-4, atol=1e-5)


def _learned(agent) -> dict[str, torch.Tensor]:
    """The tables of a tabular or linear learner, the online and target weights of a deep one."""
    tables = agent.tables()
    if tables:
        return tables
    return {k: v for k, v in agent.loss.state_dict().items() if v.is_floating_point()}


@pytest.mark.parametrize(("name", "frames"), [("central_q", 400_000), ("vdn", 150_000)])
def test_a_cuda_run_reaches_the_tiny_optimum(tmp_path, name, frames):
    """The budgets on which tests/test_registry.py's CPU runs reach 98% of value iteration."""
    cfg = load_config(
        "tiny_2uav_low",
        [
            f"agent={name}",
            "runtime.device=cuda",
            "train.envs=64",
            "train.steps_per_batch=20",
            f"train.total_frames={frames}",
            f"agents.{name}.epsilon.decay_frames={frames // 2}",
            "eval.draws=16",
            *FAST,
        ],
    )
    vi = oracle_vi(cfg.scenario, gamma=0.9, n_draws=16)
    optimum = float(
        vi.trajectory(n_slots=cfg.eval.slots).expected_reward[-cfg.eval.steady_slots :].mean()
    )
    metrics = Trainer(cfg, tmp_path / name).run()
    saved = json.loads((tmp_path / name / "metrics.json").read_text())
    assert saved["test_steady_sum_rate"] == metrics["test_steady_sum_rate"]
    assert metrics["test_steady_sum_rate"] >= 0.98 * optimum


@pytest.mark.parametrize(
    ("name", "seeding"),
    [
        ("central_q", "per_copy"),
        ("central_q", "shared"),  # one CUDA generator per seed's block of rows
        ("decentral_q", "per_copy"),
        ("linear_sarsa", "per_copy"),
        ("vdn", "per_copy"),
    ],
)
def test_stacked_seeds_on_cuda_learn_what_each_seed_learns_alone(tmp_path, name, seeding):
    """A stack's runs against the same seeds alone, on the card.

    On the CPU they are bit-identical (tests/test_stacked.py); on CUDA a kernel may round a
    K x B batch differently from a B batch, which this finds out by comparing the results.
    """
    from deepnoma.training.stacked import StackedTrainer

    base = [
        f"agent={name}",
        "runtime.device=cuda",
        "train.envs=64",
        "train.steps_per_batch=20",
        "train.total_frames=25600",
        f"train.env_seeding={seeding}",
        "eval.draws=16",
        *FAST,
    ]
    stacked = StackedTrainer(
        load_config("tiny_2uav", [*base, "train.seeds=2"]),
        [tmp_path / "s0", tmp_path / "s1"],
    ).run()
    for seed in range(2):
        alone = Trainer(load_config("tiny_2uav", [*base, f"seed={seed}"]), tmp_path / f"a{seed}")
        single = alone.run()
        assert single["test_steady_sum_rate"] == stacked[seed]["test_steady_sum_rate"]
        assert single["test_final_cells"] == stacked[seed]["test_final_cells"]


@pytest.mark.parametrize("name", ["dqn", "qmix"])
def test_a_vmapped_ensemble_on_cuda_updates_as_each_seed_alone_within_rounding(name):
    """tests/test_fused_deep.py's check of ``train.fuse_networks`` on the card."""
    from test_fused_deep import check_ensemble_against_twins

    check_ensemble_against_twins(name, (), "cuda")


def test_runtime_compile_on_cuda_steps_as_eager_within_rounding():
    """tests/test_compile.py's check of ``runtime.compile`` on the card (Triton kernels)."""
    from test_compile import assert_agree, step_both

    for eager, compiled in step_both("paper_2uav", device="cuda"):
        assert_agree(eager, compiled)
