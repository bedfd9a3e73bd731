"""The command line a Hydra user knows: options anywhere, --cfg, --info, +key, hydra.run.dir,
--version, a quiet broken pipe, a torch-free --help, and logs that suit where they go."""

import contextlib
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import deepnoma
from deepnoma.cli import main_guard
from deepnoma.commands import evaluate, reproduce, train
from deepnoma.config import load_config

ROOT = Path(__file__).resolve().parents[1]
# 40 env steps a batch: train.py trains it in about a second.
SMALL = [
    "config=small_2uav",
    "agent=central_q",
    "train.envs=8",
    "train.steps_per_batch=5",
    "train.eval_every=0",
    "eval.draws=4",
]
PROGRAMS = {"train.py": train, "evaluate.py": evaluate, "reproduce.py": reproduce}


class _Terminal(io.StringIO):
    """A captured stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def run(monkeypatch, tmp_path):
    """A program's ``main`` under ``main_guard`` in this process: (status, stdout, stderr)."""
    monkeypatch.chdir(tmp_path)

    def call(program: str, *args: str, stderr: io.StringIO | None = None):
        module = PROGRAMS[program]
        monkeypatch.setattr(sys, "argv", [program, *args])
        out, err = io.StringIO(), stderr or io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            with pytest.raises(SystemExit) as exit_info:
                main_guard(module.main, getattr(module, "usage", module.__doc__ or ""))
        return exit_info.value.code, out.getvalue(), err.getvalue()

    return call


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": "0"}


# ---------------------------------------------------------------------- options anywhere
@pytest.mark.parametrize(
    "args",
    [
        ["--cfg", "job", "config=tiny_2uav", "agent=vdn", "seed=3"],
        ["config=tiny_2uav", "agent=vdn", "seed=3", "--cfg", "job"],  # after the overrides
        ["config=tiny_2uav", "-c", "job", "agent=vdn", "seed=3"],  # between them
        ["config=tiny_2uav", "agent=vdn", "+seed=3", "--cfg=job"],  # +key=value, --opt=value
        ["-cn", "tiny_2uav", "agent=vdn", "++seed=3", "--cfg", "job"],  # --config-name
    ],
)
def test_cfg_job_works_anywhere_on_the_line(run, args):
    code, out, err = run("train.py", *args)
    assert code == 0, err
    cfg = yaml.safe_load(out)
    assert (cfg["scenario"]["name"], cfg["agent"], cfg["seed"]) == ("tiny_2uav", "vdn", 3)
    assert list(cfg["agents"]) == ["vdn"]
    assert not Path("runs").exists()  # printed, nothing trained


def test_cfg_job_package_prints_one_section(run):
    code, out, _ = run(
        "train.py", "config=tiny_2uav", "train.envs=32", "--cfg", "job", "-p", "train"
    )
    assert code == 0
    assert out.startswith("# @package train\n")
    assert yaml.safe_load(out)["envs"] == 32
    code, _, err = run("train.py", "--cfg", "job", "--package", "trian")
    assert code == 2 and "--package trian: the config has no 'trian'" in err


def test_cfg_hydra_is_hydras_own_config_with_the_run_folder(run, tmp_path):
    code, out, err = run(
        "train.py",
        "config=tiny_2uav",
        "hydra/launcher=submitit_local",
        "--cfg",
        "hydra",
        f"run_dir={tmp_path / 'r'}",
    )
    assert code == 0, err
    hydra = yaml.safe_load(out)["hydra"]
    assert hydra["run"]["dir"] == str(tmp_path / "r")
    assert hydra["launcher"]["_target_"].endswith("submitit_launcher.LocalLauncher")
    assert "++config=tiny_2uav" in hydra["overrides"]["task"]
    # Without run_dir=: where a run started now would go (deepnoma's run folder, not Hydra's).
    code, out, _ = run("train.py", "config=tiny_2uav", "agent=vdn", "seed=2", "--cfg", "hydra")
    assert code == 0
    assert re.fullmatch(
        r"runs/tiny_2uav/vdn/[0-9-]+_s2", yaml.safe_load(out)["hydra"]["run"]["dir"]
    )
    # --cfg all: the job's keys and Hydra's.
    code, out, _ = run("train.py", "--cfg", "all", "config=tiny_2uav", f"run_dir={tmp_path}")
    both = yaml.safe_load(out)
    assert both["scenario"]["name"] == "tiny_2uav" and both["hydra"]["run"]["dir"] == str(tmp_path)
    # A launcher Hydra does not have: exit 2, with the ones it has.
    code, _, err = run("train.py", "--cfg", "hydra", "hydra/launcher=nope")
    assert code == 2 and "Could not find 'hydra/launcher/nope'" in err and "joblib" in err


def test_info_is_hydras(run):
    code, out, err = run("train.py", "config=tiny_2uav", "--info", "searchpath")
    assert code == 0, err
    assert "Config search path" in out and "pkg://deepnoma.hydra_conf" in out
    code, out, _ = run("train.py", "-i", "plugins")
    assert code == 0 and "Installed Hydra Plugins" in out and "JoblibLauncher" in out


def test_multirun_cfg_job_prints_every_job(run):
    code, out, err = run("train.py", "config=tiny_2uav", "seed=0,1", "-m", "--cfg", "job")
    assert code == 0, err
    jobs = out.split("# job ")[1:]
    assert [j.splitlines()[0] for j in jobs] == [
        "0: config=tiny_2uav seed=0",
        "1: config=tiny_2uav seed=1",
    ]
    assert [yaml.safe_load(j.split("\n", 1)[1])["seed"] for j in jobs] == [0, 1]
    assert not Path("runs").exists()


def test_cfg_job_of_a_resume_shows_the_run_with_its_changes(run, tmp_path):
    from deepnoma.training.run_dir import RunDir

    cfg = load_config("tiny_2uav", ["train.total_frames=640"])
    folder = RunDir.claim(cfg, tmp_path / "r")
    folder.write_config(cfg)
    folder.release()
    code, out, err = run(
        "train.py", f"resume={tmp_path / 'r'}", "train.total_frames=1280", "--cfg", "job"
    )
    assert code == 0, err
    assert yaml.safe_load(out)["train"]["total_frames"] == 1280
    assert not (tmp_path / "r" / "checkpoints").exists()  # printed, nothing trained


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (
            ["--cgf", "job"],
            [
                "unknown option '--cgf'; did you mean --cfg?",
                "-c/--cfg job|hydra|all",
                "-i/--info [",
            ],
        ),
        (
            ["--fast"],
            ["unknown option '--fast'", "-m/--multirun", "--version", "key=value arguments"],
        ),
        (["--cfg", "yaml"], ["--cfg yaml: give one of job, hydra, all"]),
        (["--cfg"], ["--cfg needs a value"]),
        (["-m", "-r"], ["--run and -m/--multirun: give one"]),
        (["--resolve"], ["--resolve goes with --cfg"]),
        (["-cd", "my_presets"], ["-cd/--config-dir is Hydra's: set DEEPNOMA_CONFIG_DIR=FOLDER"]),
        (["~seed"], ["~seed: a deepnoma key cannot be deleted"]),
        (
            ["config=tiny_2uav", "hydra.job.chdir=true"],
            ["hydra.job.chdir=true: a single run has no use"],
        ),
        (["hydra.run.dir=a", "run_dir=b"], ["run_dir= given twice"]),
    ],
)
def test_bad_options_exit_2_naming_the_real_ones(run, args, fragments):
    code, _, err = run("train.py", *args)
    assert code == 2, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    assert not Path("runs").exists()


@pytest.mark.parametrize("program", ["evaluate.py", "reproduce.py"])
def test_evaluate_and_reproduce_list_their_options_too(run, program):
    code, _, err = run(program, "--out", "x")
    assert code == 2 and f"unknown option '--out'; {program} takes -h/--help, --version" in err


def test_hydra_run_dir_is_the_run_folder_and_launcher_keys_are_noted(run, tmp_path):
    folder = tmp_path / "here"
    code, out, err = run(
        "train.py",
        *SMALL,
        "train.total_frames=400",
        "train.progress=false",
        f"hydra.run.dir={folder}",
        "hydra/launcher=submitit_local",  # a sweep's: ignored by a single run, said once
    )
    assert code == 0, err
    assert f"run folder: {folder}" in out and (folder / "metrics.json").is_file()
    assert err.count("note: hydra/launcher=submitit_local applies to sweeps (-m)") == 1
    assert json.loads((folder / "metrics.json").read_text())["env_steps"] == 400


# ---------------------------------------------------------------------- --version, --help
def test_the_version_is_in_one_place_and_every_program_shows_it(run):
    pyproject = (ROOT / "pyproject.toml").read_text()
    project = pyproject.split("\n[project]\n", 1)[1].split("\n[", 1)[0]
    assert re.search(r"^version\s*=", project, re.M) is None  # no second copy
    assert 'dynamic = ["version"]' in project
    assert 'version = { attr = "deepnoma.__version__" }' in pyproject
    assert re.fullmatch(r"\d+\.\d+\.\d+", deepnoma.__version__)
    for program in PROGRAMS:
        code, out, _ = run(program, "config=tiny_2uav", "--version")  # anywhere on the line
        assert (code, out) == (0, f"deepnoma {deepnoma.__version__}\n"), program


@pytest.mark.parametrize("program", ["train.py", "evaluate.py"])
def test_help_into_a_closed_pipe_exits_quietly(program):
    """``train.py --help | head``: the reader has gone before the help is written."""
    read, write = os.pipe()
    os.close(read)
    try:
        out = subprocess.run(
            [sys.executable, str(ROOT / program), "--help"],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
            timeout=120,
        )
    finally:
        os.close(write)
    assert out.stderr == ""  # no BrokenPipeError traceback, no "Exception ignored"
    assert out.returncode == 141  # 128 + SIGPIPE, as a process the signal stops


def test_help_lists_learners_presets_and_keys_without_importing_torch(tmp_path):
    plugin = ROOT / "examples" / "plugin_learner.py"
    probe = (
        "import runpy, sys\n"
        "sys.argv = ['train.py', '--help']\n"
        "try:\n"
        f"    runpy.run_path({str(ROOT / 'train.py')!r}, run_name='__main__')\n"
        "except SystemExit as e:\n"
        "    sys.stderr.write(f'exit {e.code} torch {\"torch\" in sys.modules}')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, env=_env(), timeout=120
    )
    assert out.stderr == "exit 0 torch False"
    text = out.stdout
    learners = "central_q | decentral_q | independent_q | linear_sarsa | dqn | idqn | vdn | qmix"
    assert learners in " ".join(text.split())
    assert "tiny_2uav" in text and "paper_2uav_decentral" in text
    keys = text.split("Learners and their keys", 1)[1].split("Presets:", 1)[0]
    assert "alpha alpha_schedule" in keys and "epsilon.{start,end,decay_frames,kind}" in keys
    assert "qmix also: mixing_embed_dim" in keys
    # A plugin's learner is listed too (its module may import what it needs).
    env = {**_env(), "DEEPNOMA_PLUGINS": str(plugin)}
    out = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,
    )
    assert out.returncode == 0 and "| plugin_q" in out.stdout


def test_the_startup_benchmark_reports_the_help_without_torch():
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "cli_startup.py"),
            "--repeat",
            "1",
            "--no-reference",
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if line.startswith("| python ")]
    assert [r.split(" | ")[0] for r in rows] == [
        "| python train.py --help",
        "| python train.py --version",
        "| python evaluate.py --help",
        "| python reproduce.py --help",
    ]
    assert all(r.endswith("| no |") for r in rows)  # none of them imports torch


# ---------------------------------------------------------------------- logs
def test_a_log_that_is_no_terminal_has_plain_lines_and_the_rounded_total(tmp_path):
    """Through a pipe (a CI log): no carriage return, no colour code, no nan, one notice."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *SMALL, "train.total_frames=1990", "run_dir=r"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    err = out.stderr
    assert "\r" not in err and "\x1b[" not in err and "nan" not in err
    assert err.count("is not a whole number of batches") == 1 and "training 2,000" in err
    lines = [line for line in err.splitlines() if line.startswith("small_2uav/central_q s0: ")]
    assert lines and lines[-1].startswith("small_2uav/central_q s0: 2.00k/2.00k steps (100%)")
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["env_steps"] == 2000


def test_a_terminal_bar_counts_to_the_rounded_total(run, tmp_path):
    code, _, err = run(
        "train.py",
        *SMALL,
        "train.total_frames=1990",
        f"run_dir={tmp_path / 'r'}",
        stderr=_Terminal(),
    )
    assert code == 0, err
    assert "\r" in err  # tqdm's live bar, redrawn in place
    assert "2.00k/2.00k" in err and "/1.99k" not in err  # its total: the frames it trains


def test_plain_progress_lines(tmp_path):
    import time

    from deepnoma.progress import PlainProgress, progress_bar

    stream = io.StringIO()
    assert isinstance(progress_bar(100, file=stream), PlainProgress)
    bar = PlainProgress(2000, "run", unit="step", unit_scale=True, every_s=0.0, file=stream)
    bar.set_postfix({"ret": "1.5"})
    bar.refresh()  # no progress yet: no rate and no time left, never "nan"
    time.sleep(0.01)
    bar.update(1000)
    bar.n = 2000
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("run: 0/2.00k steps (0%), ") and "left" not in lines[0]
    assert lines[1].startswith("run: 1.00k/2.00k steps (50%), ") and " left, ret=1.5" in lines[1]
    assert lines[-1].startswith("run: 2.00k/2.00k steps (100%)") and "left" not in lines[-1]
    text = stream.getvalue()
    assert "\r" not in text and "\x1b" not in text and "nan" not in text


@pytest.mark.parametrize(("gamma", "solved"), [(0.9, "oracle_vi"), (None, None)])
def test_the_baselines_progress_names_what_is_solved(gamma, solved):
    from deepnoma.evaluation.report import _baselines
    from deepnoma.test_scenario import common_draws

    cfg = load_config("tiny_2uav", ["eval.draws=4"])
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        out = _baselines(cfg.scenario, cfg.eval, common_draws(cfg.scenario, cfg.eval), gamma, True)
    lines = err.getvalue().splitlines()
    names = ["optimization", "oracle_static", *([solved] if solved else []), "random policy"]
    assert list(out.methods) == names[:-1]
    # A line as each one starts (this is no terminal), then the ones solved, and nothing else.
    assert [line.rsplit(", solving ", 1)[-1] for line in lines[:-1]] == names
    assert "(100%)" in lines[-1] and lines[-1].endswith(f"solved {', '.join(names)}")
    assert "\r" not in err.getvalue() and "steps/s" not in err.getvalue()


# ---------------------------------------------------------------------- a sweep's own lines
def test_a_sweep_reports_each_job_event_once_above_its_bar(tmp_path):
    from deepnoma.sweep import Job, _Progress
    from deepnoma.training.run_dir import RunDir

    cfg = load_config("tiny_2uav")
    jobs = [Job([f"seed={k}"], cfg) for k in range(4)]
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    metrics = {
        "agent": "central_q",
        "seed": 2,
        "env_steps": 640,
        "wall_time_s": 1.0,
        "test_steady_sum_rate": 40.5,
        "checkpoint": "step_640.pt",
    }
    (earlier / RunDir.METRICS).write_text(json.dumps(metrics))
    for num, outcome in (
        (0, {"status": "running", "overrides": ["seed=0"]}),
        (1, {"status": "failed", "error": "train.envs: bad\nmore", "overrides": ["seed=1"]}),
        (2, {"status": "reused", "run": str(earlier), "overrides": ["seed=2"]}),
    ):
        RunDir(tmp_path / str(num)).path.mkdir()
        RunDir(tmp_path / str(num)).record_outcome(outcome)
    (tmp_path / "0" / RunDir.PROGRESS).write_text(json.dumps({"frames": 640}))

    class Bar:
        def __init__(self) -> None:
            self.lines: list[str] = []

        def write(self, line: str) -> None:
            self.lines.append(line)

    bar, watcher = Bar(), _Progress(tmp_path, jobs)
    assert watcher._look(bar) == (640 + cfg.planned_frames * 2, 2)
    assert watcher._look(bar) == (640 + cfg.planned_frames * 2, 2)  # nothing new: no line
    assert bar.lines == [
        f"job 0 (seed=0): runs in {tmp_path / '0'}",
        "job 1 (seed=1): failed: train.envs: bad",
        f"job 2 (seed=2): reused, steady sum-rate 40.500: {earlier}",
    ]  # job 3 has not started: nothing yet
    metrics["test_steady_sum_rate"] = 41.0
    (tmp_path / "0" / RunDir.METRICS).write_text(json.dumps(metrics))
    watcher._look(bar)
    assert bar.lines[3:] == [f"job 0 (seed=0): finished, steady sum-rate 41.000: {tmp_path / '0'}"]
