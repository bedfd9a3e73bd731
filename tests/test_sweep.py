"""Multirun through Hydra: expansion, validation before launch, each launcher running real jobs."""

import importlib.util
import json
from pathlib import Path

import pytest
import torch
import yaml

from deepnoma.commands.evaluate import find_runs
from deepnoma.config import load_config
from deepnoma.errors import CliError
from deepnoma.sweep import expand_sweep, stack_seed_sweep
from deepnoma.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "config=tiny_2uav",
    "train.envs=16",
    "train.total_frames=1920",
    "train.eval_every=0",
    "eval.draws=4",
]


def _rows(folder: Path) -> list[dict]:
    return json.loads((folder / "summary.json").read_text())


def test_sweeps_expand_like_hydra():
    assert expand_sweep(["agent=central_q,dqn", "seed=range(2)", "train.envs=8"]) == [
        ["agent=central_q", "seed=0", "train.envs=8"],
        ["agent=central_q", "seed=1", "train.envs=8"],
        ["agent=dqn", "seed=0", "train.envs=8"],
        ["agent=dqn", "seed=1", "train.envs=8"],
    ]
    assert expand_sweep(["scenario.start=[[1,1],[2,2]]"]) == [["scenario.start=[[1,1],[2,2]]"]]


def test_stack_seeds_turns_swept_consecutive_seeds_into_one_stack():
    assert stack_seed_sweep(["agent=central_q,dqn", "seed=range(3, 8)", "train.envs=8"]) == [
        "agent=central_q,dqn",
        "train.envs=8",
        "seed=3",
        "train.seeds=5",
    ]
    assert stack_seed_sweep(["seed=4,5"])[-2:] == ["seed=4", "train.seeds=2"]
    assert stack_seed_sweep(["agent=dqn"]) == ["agent=dqn"]  # nothing swept: one seed
    for bad, match in (
        (["seed=0,2"], "consecutive increasing seeds"),
        (["seed=range(2)", "train.seeds=2"], "drop one of them"),
    ):
        with pytest.raises(CliError, match=match):
            stack_seed_sweep(bad)


def test_a_bad_job_stops_the_sweep_before_anything_runs(tmp_path, run_script):
    out = run_script(
        str(ROOT / "train.py"), "-m", *TINY, "agent=central_q,centrl_q", "seed=0,1", cwd=tmp_path
    )
    assert out.returncode == 2, out.stderr
    assert "2 of 4 jobs are invalid" in out.stderr and "did you mean 'central_q'" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "runs").exists()


def test_cfg_job_prints_the_resolved_config_of_the_chosen_learner(run_script):
    out = run_script("train.py", "--cfg", "job", "config=n4_uav", "agent=vdn", "seed=3")
    assert out.returncode == 0, out.stderr
    cfg = yaml.safe_load(out.stdout)
    assert cfg["seed"] == 3 and cfg["agent"] == "vdn" and list(cfg["agents"]) == ["vdn"]
    assert cfg["scenario"]["n_uavs"] == 4


def test_joblib_multirun_equals_single_runs_and_reuses_them(tmp_path, run_script):
    sweep_dir = tmp_path / "runs" / "sweep"  # under runs/, where reuse=true looks
    # 1900 env steps: not whole batches of 640, so each job trains 1920.
    tiny = [
        a if not a.startswith("train.total_frames=") else "train.total_frames=1900" for a in TINY
    ]
    args = ["-m", *tiny, "agent=central_q", "seed=0,1", f"hydra.sweep.dir={sweep_dir}"]
    out = run_script(str(ROOT / "train.py"), *args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    # The sweep says it once; its jobs say nothing where its bar is (here a log: plain lines).
    assert out.stderr.count("is not a whole number of batches") == 1
    assert "2 of the 2 runs train 1,920" in out.stderr
    assert "run folder:" not in out.stdout + out.stderr
    for job in ("job 0 (", "job 1 ("):
        assert f"{job}{' '.join([*tiny, 'agent=central_q'])}" in out.stderr
    assert out.stderr.count(": finished, steady sum-rate ") == 2
    assert "\r" not in out.stderr and "\x1b[" not in out.stderr and "nan" not in out.stderr
    rows = _rows(sweep_dir)
    assert [(r["seed"], r["status"]) for r in rows] == [(0, "finished"), (1, "finished")]
    assert [Path(r["run"]).name for r in rows] == ["0", "1"]
    provenance = json.loads((sweep_dir / "1" / "provenance.json").read_text())
    assert provenance[-1]["launcher"] == "JoblibLauncher"
    # A job trains exactly what the same single run trains (here through the Trainer that
    # train.py calls, sparing a process).
    single = tmp_path / "single"
    cfg = load_config("tiny_2uav", [*tiny[1:], "agent=central_q", "seed=1", "train.progress=false"])
    Trainer(cfg, single).run()
    a = torch.load(single / "tables.pt")["q"]
    assert torch.equal(a, torch.load(sweep_dir / "1" / "tables.pt")["q"])
    # The same sweep again with reuse=true finds both runs and trains nothing.
    again = tmp_path / "again"
    out = run_script(
        str(ROOT / "train.py"),
        *tiny,
        "agent=central_q",
        "seed=0,1",
        "reuse=true",
        f"hydra.sweep.dir={again}",
        "-m",  # anywhere on the line
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    rows = _rows(again)
    assert all(r["reused"] and not r["continued"] for r in rows)
    assert [Path(r["run"]).name for r in rows] == ["0", "1"]
    summary = (again / "summary.md").read_text()
    assert (
        summary.count(" | finished | reused | ") == 2
        and "origin: trained (by this sweep)" in summary
    )
    assert out.stderr.count(": reused, steady sum-rate ") == 2
    assert all(not r["reused"] for r in _rows(sweep_dir))
    assert (sweep_dir / "summary.md").read_text().count(" | finished | trained | ") == 2
    # evaluate.py reads a sweep folder directly, the runs its jobs reused included.
    out = run_script("evaluate.py", str(again), f"out={tmp_path / 'report'}", "eval.draws=4")
    assert out.returncode == 0, out.stderr
    assert "| central_q | 2 |" in (tmp_path / "report" / "table.md").read_text()
    # Other values in the first sweep's folder would send job 0 (seed 2) into the folder of
    # seed 0's run: refused before anything runs, and that run is untouched.
    before = (sweep_dir / "0" / "config.yaml").read_text()
    out = run_script(
        str(ROOT / "train.py"), *args[:-2], "seed=2,0", f"hydra.sweep.dir={sweep_dir}", cwd=tmp_path
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"{sweep_dir / '0'} holds another run (differs in seed)" in out.stderr
    assert "choose a new hydra.sweep.dir=" in out.stderr
    assert (sweep_dir / "0" / "config.yaml").read_text() == before
    assert not (sweep_dir / "2").exists()


def test_a_sweep_job_can_stack_seeds_one_run_folder_each(tmp_path, run_script):
    # stack_seeds=true: the swept seeds as one job of train.seeds=2 (default shared seeding).
    sweep_dir = tmp_path / "runs" / "stacked"
    args = [
        "-m",
        *TINY,
        "agent=decentral_q",
        "seed=range(2)",
        "stack_seeds=true",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    out = run_script(str(ROOT / "train.py"), *args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rows = _rows(sweep_dir)
    assert [(r["job"], r["agent"], r["seed"], r["status"]) for r in rows] == [
        (0, "decentral_q", 0, "finished"),
        (0, "decentral_q", 1, "finished"),
    ]
    assert [Path(r["run"]).relative_to(sweep_dir).as_posix() for r in rows] == ["0/s0", "0/s1"]
    # Each run is the single run of its seed (tests/test_stacked.py checks every bit of it).
    overrides = [*TINY[1:], "agent=decentral_q", "seed=1"]
    Trainer(load_config("tiny_2uav", [*overrides, "train.progress=false"]), tmp_path / "s").run()
    alone = torch.load(tmp_path / "s" / "tables.pt")
    stacked = torch.load(sweep_dir / "0" / "s1" / "tables.pt")
    assert alone.keys() == stacked.keys()
    for key in alone:
        assert torch.equal(alone[key], stacked[key]), key
    # Run again (a requeue): the job finds its runs finished and trains nothing.
    before = (sweep_dir / "0" / "s1" / "metrics.json").read_text()
    out = run_script(str(ROOT / "train.py"), *args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (sweep_dir / "0" / "s1" / "metrics.json").read_text() == before
    # evaluate.py reads the sweep folder's summary: both runs of the job.
    assert find_runs([str(sweep_dir)]) == [Path(r["run"]) for r in _rows(sweep_dir)]


def test_submitit_local_launcher_runs_real_jobs(tmp_path, run_script):
    sweep_dir = tmp_path / "sweep"
    out = run_script(
        str(ROOT / "train.py"),
        "-m",
        *TINY,
        "agent=decentral_q",
        "seed=0,1",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=5",
        f"hydra.sweep.dir={sweep_dir}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    rows = _rows(sweep_dir)
    assert [r["status"] for r in rows] == ["finished", "finished"]
    assert list((sweep_dir / ".submitit").iterdir())  # submitit's own job records
    provenance = json.loads((sweep_dir / "0" / "provenance.json").read_text())
    assert provenance[-1]["launcher"] == "LocalLauncher"


def test_the_slurm_example_config_composes():
    from hydra import compose, initialize_config_module

    with initialize_config_module("deepnoma.hydra_conf", version_base="1.3"):
        cfg = compose(
            "train",
            overrides=["hydra/launcher=slurm", "hydra.launcher.partition=gpu"],
            return_hydra_config=True,
        )
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert (launcher.partition, launcher.array_parallelism, launcher.cpus_per_task) == (
        "gpu",
        64,
        2,
    )


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is None,
    reason="the Ray launcher is an optional extra: pip install 'deepnoma[ray]'",
)
def test_ray_launcher_runs_real_jobs_on_a_local_ray(tmp_path, run_script):
    sweep_dir = tmp_path / "sweep"
    out = run_script(
        str(ROOT / "train.py"),
        "-m",
        *TINY,
        "agent=central_q",
        "seed=0,1",
        "hydra/launcher=ray",
        "+hydra.launcher.ray.init.num_cpus=2",
        "+hydra.launcher.ray.init.include_dashboard=false",
        f"hydra.sweep.dir={sweep_dir}",
        cwd=tmp_path,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    rows = _rows(sweep_dir)
    assert [r["status"] for r in rows] == ["finished", "finished"]
    provenance = json.loads((sweep_dir / "0" / "provenance.json").read_text())
    assert provenance[-1]["launcher"] == "RayLauncher"


@pytest.mark.skipif(
    importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
    reason="the Optuna sweeper is an optional extra: pip install 'deepnoma[optuna]'",
)
def test_optuna_sweeper_maximizes_the_test_sum_rate_over_real_jobs(tmp_path, run_script):
    sweep_dir = tmp_path / "sweep"
    out = run_script(
        str(ROOT / "train.py"),
        "-m",
        *TINY,
        "agent=central_q",
        "hydra/sweeper=optuna",
        "hydra.sweeper.n_trials=3",
        "hydra.sweeper.n_jobs=1",
        "agents.central_q.alpha=interval(0.05,0.5)",
        f"hydra.sweep.dir={sweep_dir}",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    rows = _rows(sweep_dir)
    assert [r["status"] for r in rows] == ["finished"] * 3
    alphas = [float(r["overrides"].split("alpha=")[1].split()[0]) for r in rows]
    assert len(set(alphas)) == 3 and all(0.05 <= a <= 0.5 for a in alphas)
    best = yaml.safe_load((sweep_dir / "optimization_results.yaml").read_text())
    # The objective Optuna saw is each run's final test sum-rate; it kept the largest.
    assert best["best_value"] == max(r["test_steady_sum_rate"] for r in rows)
    # The ends of the interval were validated before launch: an impossible one stops the sweep.
    bad = run_script(
        str(ROOT / "train.py"),
        "-m",
        *TINY,
        "hydra/sweeper=optuna",
        "agents.central_q.alpha=interval(0.05,1.5)",
        f"hydra.sweep.dir={tmp_path / 'bad'}",
        cwd=tmp_path,
    )
    assert bad.returncode == 2 and "alpha" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "bad").exists()


def test_train_help_lists_every_preset_and_launcher():
    from deepnoma.commands import train
    from deepnoma.config import available_presets

    text = train.usage()
    for preset in available_presets():
        assert preset in text, preset
    launchers = (
        Path(__file__).resolve().parents[1] / "deepnoma" / "hydra_conf" / "hydra" / "launcher"
    )
    for name in [
        "joblib",
        "submitit_local",
        "submitit_slurm",
        "ray",
        *(p.stem for p in launchers.glob("*.yaml")),
    ]:
        assert name in train.__doc__, name
