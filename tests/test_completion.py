"""Tab completion: the bash script offers real presets, learners and every config key."""

import shutil
import subprocess

import pytest
import yaml

from deepnoma.completion import bash_script, config_keys, shell_completion
from deepnoma.config import load_config
from deepnoma.errors import CliError
from deepnoma.training.run_dir import run_config_yaml


def _leaves(tree: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out += _leaves(value, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}=")
    return out


@pytest.mark.parametrize(
    ("preset", "agent"), [("paper_2uav", "central_q"), ("n4_uav_moving", "vdn")]
)
def test_every_key_of_a_saved_config_is_offered(preset, agent):
    dumped = yaml.safe_load(run_config_yaml(load_config(preset, [f"agent={agent}"])))
    keys = set(config_keys())
    missing = [k for k in _leaves(dumped) if k not in keys]
    assert not missing
    assert {"config=paper_2uav", "agent=qmix"}.isdisjoint(keys)  # choices are not keys
    assert {"agents.qmix.gamma=", "scenario.users.motion=", "scenario.channel.rician_k="} <= keys


def test_an_unknown_shell_is_a_clear_error():
    with pytest.raises(CliError, match="supported shells are bash"):
        shell_completion(["fish"])
    with pytest.raises(CliError, match="takes nothing after the shell, got 'zsh'"):
        shell_completion(["bash", "zsh"])


def _complete(tmp_path, lines: str, before: str = "") -> list[str]:
    """Each line's completion: ``t WORD...`` runs the function bash would call for WORD[0]."""
    script = tmp_path / "complete.sh"
    script.write_text(bash_script())
    probe = f"""
{before}
source {script}
t() {{ COMP_WORDS=("$@"); COMP_CWORD=$((${{#COMP_WORDS[@]}}-1)); COMPREPLY=()
      local spec=$(complete -p "$1" 2>/dev/null) f=""
      [[ $spec =~ -F\\ ([^ ]+) ]] && f=${{BASH_REMATCH[1]}}
      local word=${{COMP_WORDS[COMP_CWORD]}} prev=${{COMP_WORDS[COMP_CWORD-1]}}
      [[ -n $f ]] && "$f" "$1" "$word" "$prev" 2>/dev/null
      echo "${{COMPREPLY[*]}}"; }}
{lines}
"""
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, check=True)
    return out.stdout.splitlines()


needs_bash = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


@needs_bash
def test_bash_completes_values_after_the_equals_sign(tmp_path):
    lines = _complete(
        tmp_path,
        """
t python train.py config = paper_2uav_de
t deepnoma-train agent =
t train.py agents.central_q.alpha_s
t python train.py hydra/launcher = submitit_s
t python other.py config
""",
    )
    assert lines[0] == "paper_2uav_decentral"
    assert {"central_q", "decentral_q", "vdn", "qmix"} <= set(lines[1].split())
    assert lines[2] == "agents.central_q.alpha_schedule="
    assert lines[3] == "submitit_slurm"
    assert "config=" not in lines[4]  # another script's arguments are left to bash


@needs_bash
def test_bash_completes_the_values_of_literal_and_bool_keys(tmp_path):
    lines = _complete(
        tmp_path,
        """
t train.py logger =
t python train.py train.env_seeding =
t train.py agents.central_q.alpha_schedule =
t train.py scenario.hover =
t train.py --cfg ''
t deepnoma-train config=tiny_2uav --info def
""",
    )
    assert set(lines[0].split()) == {"tensorboard", "csv", "wandb", "mlflow"}
    assert set(lines[1].split()) == {"auto", "shared", "per_copy"}
    assert set(lines[2].split()) == {"constant", "visits"}
    assert set(lines[3].split()) == {"true", "false"}
    assert set(lines[4].split()) == {"job", "hydra", "all"}
    assert set(lines[5].split()) == {"defaults", "defaults-tree"}


@needs_bash
def test_bash_completes_evaluate_and_reproduce(tmp_path):
    (tmp_path / "runs" / "paper_2uav").mkdir(parents=True)
    lines = _complete(
        tmp_path,
        f"""
cd {tmp_path}
t evaluate.py ru
t python evaluate.py runs/paper_2uav formats = p
t deepnoma-evaluate eval.figure_width =
t evaluate.py animation =
t python reproduce.py learners = central_q,de
t reproduce.py stack =
t deepnoma-reproduce train.total_fr
""",
    )
    assert lines[0] == "runs"  # run folders (bash shows them with their "/")
    assert set(lines[1].split()) == {"png", "pdf"}
    assert set(lines[2].split()) == {"single", "double"}
    assert set(lines[3].split()) == {"true", "false"}
    assert lines[4] == "central_q,decentral_q"
    assert set(lines[5].split()) == {"auto", "true", "false"}
    assert lines[6] == "train.total_frames="


@needs_bash
def test_python_keeps_its_own_completion_for_other_scripts_and_modules(tmp_path):
    # bash-completion's python completion stands in for a function that completes modules.
    before = """
_fake_python() { COMPREPLY=("fake:$2"); }
complete -F _fake_python python
"""
    lines = _complete(
        tmp_path,
        """
t python -m deepnoma.
t python train.py agent = vd
t python3 train.py logger = cs
complete -p python
""",
        before,
    )
    assert lines[0] == "fake:deepnoma."  # python -m deepnoma.<TAB> still goes to python's
    assert lines[1] == "vdn"
    assert lines[2] == "csv"  # python3 had no completion: ours, files otherwise
    assert "_deepnoma_python" in lines[3]
    assert (
        "python3"
        not in bash_script().split("_deepnoma_wrap_python python\n", 1)[0].split("complete ")[-1]
    )  # no "complete ... python python3" line takes over every python completion
