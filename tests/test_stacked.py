"""Stacked seeds (train.seeds=K): each run of a stack is exactly the run its seed trains alone."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import tb_scalars

from deepnoma.agents import AGENTS, SeedLearner, SeedStack
from deepnoma.config import ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import copy_seeds
from deepnoma.errors import RunDirError
from deepnoma.training.stacked import (
    StackedTrainer,
    merge_env_states,
    plan_stack,
    slice_env_state,
    train_stacked,
)
from deepnoma.training.trainer import RunInterrupted, Trainer, run_seeds

TINY = [
    "train.envs=16",
    "train.steps_per_batch=10",
    "train.total_frames=9600",
    "train.eval_every=4",
    "train.checkpoint_every=3",
    "train.log_every=2",
    "train.progress=false",
    "eval.draws=32",
]
PER_COPY = ("train.env_seeding=per_copy",)  # the default is shared: one generator per seed


def _VISITS(agent: str) -> tuple[str, ...]:
    return (f"agents.{agent}.alpha_schedule=visits", f"agents.{agent}.alpha_power=0.7")


def _config(agent: str, seed: int, *extra: str, preset: str = "paper_2uav"):
    return load_config(preset, [f"agent={agent}", f"seed={seed}", *TINY, *extra])


def _equal_trees(a, b, path: str = "") -> None:
    """Every tensor and value of two checkpoint trees equal (wall-clock times aside)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            if key != "wall_time":
                _equal_trees(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            if not path.endswith(".evals"):  # [frames, wall time, steady, last]
                _equal_trees(x, y, f"{path}[{i}]")
            else:
                assert x[0] == y[0] and x[2:] == y[2:], path
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    else:
        assert a == b, path


def _same_run(stacked: Path, single: Path) -> None:
    """Two run folders hold the same training: tables, curves, checkpoints, scalars."""
    a, b = torch.load(stacked / "tables.pt"), torch.load(single / "tables.pt")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    with np.load(stacked / "curves.npz") as x, np.load(single / "curves.npz") as y:
        assert x.files == y.files
        for key in x.files:
            if not key.endswith("wall_time"):  # wall-clock, not part of the result
                assert np.array_equal(x[key], y[key]), key
    names = sorted(p.name for p in (stacked / "checkpoints").iterdir())
    assert names == sorted(p.name for p in (single / "checkpoints").iterdir())
    for name in names:
        ca = torch.load(stacked / "checkpoints" / name, weights_only=False)
        cb = torch.load(single / "checkpoints" / name, weights_only=False)
        _equal_trees(ca["env"], cb["env"], "env")
        _equal_trees(ca["agent"], cb["agent"], "agent")
        _equal_trees(ca["progress"], cb["progress"], "progress")
    assert tb_scalars(stacked) == tb_scalars(single)
    ma = json.loads((stacked / "metrics.json").read_text())
    mb = json.loads((single / "metrics.json").read_text())
    for key in ("env_steps", "episodes", "seed", "kind"):
        assert ma[key] == mb[key], key
    # A control run's test, or a prediction run's exact objectives and their reference.
    for key in ("test_steady_sum_rate", "test_final_cells", "objectives", "reference"):
        assert ma.get(key) == mb.get(key), key


@pytest.mark.parametrize(
    ("agent", "preset", "extra"),
    [
        ("central_q", "paper_2uav", ()),  # the reproduction's runs, stacked
        ("central_q", "paper_2uav", PER_COPY),
        pytest.param(
            "decentral_q", "paper_2uav", ("scenario.users.model=moving",), marks=pytest.mark.slow
        ),
        pytest.param(
            "decentral_q",
            "paper_2uav",
            ("scenario.users.model=moving", *PER_COPY),
            marks=pytest.mark.slow,
        ),
        pytest.param("linear_sarsa", "paper_2uav", PER_COPY, marks=pytest.mark.slow),
        # Fused tabular learners (one policy call and one update for the stack) with step
        # sizes by visit counts (a power: its rounding depends on an element's position) and
        # M = B T not a multiple of any vector width; on a small grid, where the bootstrap
        # max and the greedy choice come from tables of every state.
        (
            "independent_q",
            "small_2uav",
            ("train.envs=13", "train.total_frames=3900", *_VISITS("independent_q"), *PER_COPY),
        ),
        ("central_q", "small_2uav", ("train.envs=41", *_VISITS("central_q"))),
        pytest.param(
            "decentral_q",
            "small_2uav",
            ("train.envs=41", "train.total_frames=12300"),
            marks=pytest.mark.slow,
        ),
        ("linear_sarsa", "small_2uav", ("train.envs=41",)),
        # n-step windows pending across batches (T = 10 does not divide the 20-slot episodes
        # into windows of 3), and the off-policy linear learners (Greedy-GQ's second weights).
        (
            "linear_sarsa",
            "small_2uav",
            ("train.envs=41", "agents.linear_sarsa.n_steps=3", "train.total_frames=8200"),
        ),
        ("linear_q", "small_2uav", ("train.envs=41", "train.total_frames=8200")),
        ("greedy_gq", "small_2uav", ("train.envs=41", "train.total_frames=8200")),
        # Sparse joint counts (4 UAVs: 200^4 joint states), which each member keeps itself.
        pytest.param(  # fused exactly in tests/test_tabular.py too
            "decentral_q",
            "n4_uav",
            ("train.envs=24", "train.total_frames=4800", *PER_COPY),
            marks=pytest.mark.slow,
        ),
        # A deep learner: its networks, replay and optimizer state as well (past its warm-up).
        ("vdn", "tiny_2uav", ("train.total_frames=3200", "agents.vdn.learning_starts=800")),
        # Prediction learners: n-step windows and emphatic follow-on traces carried across
        # batches of 10 slots (episodes of 20), importance ratios of the behaviour's actions;
        # a network's initial parameters and gradients per member; LSTD's solves per member.
        ("n_step_td", "tiny_2uav", ()),
        ("emphatic_td", "tiny_2uav", ()),
        pytest.param(
            "gradient_mc",
            "tiny_2uav",
            ("agents.gradient_mc.features=network", "agents.gradient_mc.alpha=0.001"),
            marks=pytest.mark.slow,
        ),
        pytest.param("lstd", "small_2uav", (), marks=pytest.mark.slow),
    ],
)
def test_each_stacked_seed_is_its_single_run_bit_for_bit(tmp_path, agent, preset, extra):
    k, seed = (2 if agent == "vdn" else 3), 5  # the deep learner's runs cost the most
    cfg = _config(agent, seed, f"train.seeds={k}", *extra, preset=preset)
    trainer = StackedTrainer(cfg, [tmp_path / f"stack{i}" for i in range(k)])
    stacked = trainer.run()
    # One learner of K members: the tabular and linear ones with a leading member axis, the
    # deep one as its members in turn.
    assert trainer.agent.n_members == k
    assert isinstance(trainer.agent, SeedStack) == issubclass(AGENTS[agent], SeedLearner)
    assert [m["seed"] for m in stacked] == list(range(seed, seed + k))
    for i in range(k):
        Trainer(_config(agent, seed + i, *extra, preset=preset), tmp_path / f"single{i}").run()
        _same_run(tmp_path / f"stack{i}", tmp_path / f"single{i}")
    # The seeds really differ: no run of the stack copied another's learner.
    last = sorted((tmp_path / "stack0" / "checkpoints").iterdir())[-1].name
    learners = [
        torch.load(tmp_path / f"stack{i}" / "checkpoints" / last, weights_only=False)["agent"]
        for i in (0, 1)
    ]
    with pytest.raises(AssertionError):
        _equal_trees(*learners)


def test_a_stack_resumes_together_and_each_run_resumes_alone(tmp_path):
    cfg = _config("central_q", 0, "train.seeds=2")
    with pytest.raises(RunInterrupted):
        StackedTrainer(cfg, [tmp_path / "s0", tmp_path / "s1"]).run(stop_after=4)
    alone = tmp_path / "alone1"
    shutil.copytree(tmp_path / "s1", alone)
    (alone / ".lock").unlink(missing_ok=True)
    # What python train.py ... run_dir=<tmp_path> reuse=true does: resume both, together.
    train_stacked(cfg, str(tmp_path), True, [])
    Trainer(_config("central_q", 1), alone).run(resume=True)
    for i in range(2):
        Trainer(_config("central_q", i), tmp_path / f"single{i}").run()
        _same_run(tmp_path / f"s{i}", tmp_path / f"single{i}")
    _same_run(alone, tmp_path / "single1")


def test_runs_at_different_steps_are_not_stacked(tmp_path):
    cfg = _config("central_q", 0, "train.seeds=2")
    with pytest.raises(RunInterrupted):
        StackedTrainer(cfg, [tmp_path / "s0", tmp_path / "s1"]).run(stop_after=3)
    Trainer(_config("central_q", 1), tmp_path / "s1").run(resume=True)  # s1 finishes alone
    bigger = _config("central_q", 0, "train.seeds=2", "train.total_frames=19200")
    with pytest.raises(RunDirError, match="different env steps"):
        StackedTrainer(bigger, [tmp_path / "s0", tmp_path / "s1"], resume=[True, True]).run()
    assert (tmp_path / "s1" / "metrics.json").is_file()  # refused before anything changed
    # train.py's planning trains them as separate stacks instead: each to the new budget.
    runs = train_stacked(bigger, str(tmp_path), True, [])
    assert [path.name for path, _ in runs] == ["s0", "s1"]
    assert [m["env_steps"] for _, m in runs] == [19200, 19200]
    assert [m["seed"] for _, m in runs] == [0, 1]


@pytest.mark.parametrize("seeding", ["shared", "per_copy"])
def test_env_slices_round_trip_and_match_a_single_env(seeding):
    cfg = _config("decentral_q", 0, "scenario.users.model=moving")
    b, seeds = 4, [run_seeds(s)[0] for s in (3, 4)]
    stacked = UavNomaEnv(cfg.scenario, batch_size=2 * b, seed=seeds[0], seeding=seeding)
    if seeding == "per_copy":
        stacked.sim.set_copy_seeds(torch.cat([copy_seeds(s, b) for s in seeds]))
    else:
        stacked.sim.set_block_seeds(seeds)
    single = UavNomaEnv(cfg.scenario, batch_size=b, seed=seeds[1], seeding=seeding)
    action = torch.zeros(2 * b, cfg.scenario.n_uavs, dtype=torch.long)
    for _ in range(7):
        stacked.sim.step(action)
        single.sim.step(action[:b])
    state = stacked.state_dict()
    parts = [slice_env_state(state, i, b, seeds[i], torch.device("cpu")) for i in range(2)]
    _equal_trees(parts[1], single.state_dict())
    _equal_trees(
        merge_env_states(parts)["_extra_state"],
        {**state["_extra_state"], "generator": parts[0]["_extra_state"]["generator"]},
    )


def test_stacking_takes_either_seeding_and_refuses_what_it_cannot_do():
    for seeding in ("shared", "per_copy"):
        load_config("paper_2uav", ["train.seeds=2", f"train.env_seeding={seeding}"])
    env = UavNomaEnv("paper_2uav", batch_size=2)
    with pytest.raises(ConfigError, match="per_copy"):
        env.sim.set_copy_seeds(torch.tensor([1, 2]))
    with pytest.raises(ConfigError, match="StackedTrainer"):
        Trainer(_config("central_q", 0, "train.seeds=2"))


def test_train_py_stacks_seeds_into_one_folder_each(tmp_path, run_script):
    args = [
        "train.py",
        "config=small_2uav_det",
        "agent=decentral_q",
        "seed=3",
        "train.envs=16",
        "train.total_frames=3200",
        "train.progress=false",
        "train.seeds=2",
        f"run_dir={tmp_path / 'stack'}",
    ]
    out = run_script(*args)
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout[out.stdout.index("[") :])
    assert [m["seed"] for m in metrics] == [3, 4]
    assert sorted(p.name for p in (tmp_path / "stack").iterdir()) == ["s3", "s4"]
    saved = load_config(str(tmp_path / "stack" / "s4" / "config.yaml"))
    assert saved.seed == 4 and saved.train.seeds == 1  # an ordinary single-seed run
    cfg = load_config("small_2uav_det", [a for a in args[2:] if not a.startswith("run_dir=")])
    with pytest.raises(RunDirError, match="s3 already holds a run"):
        plan_stack(cfg, tmp_path / "stack", reuse=False)  # the same command again
    reused = run_script(*args, "reuse=true")
    assert reused.returncode == 0, reused.stderr
    assert "reusing the finished run" in reused.stdout
