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


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_bash_completes_values_after_the_equals_sign(tmp_path):
    script = tmp_path / "complete.sh"
    script.write_text(bash_script())
    probe = f"""
source {script}
t() {{ COMP_WORDS=("$@"); COMP_CWORD=$((${{#COMP_WORDS[@]}}-1)); COMPREPLY=()
      _deepnoma_train 2>/dev/null; echo "${{COMPREPLY[*]}}"; }}
t python train.py config = paper_2uav_de
t deepnoma-train agent =
t train.py agents.central_q.alpha_s
t python train.py hydra/launcher = submitit_s
t python other.py config
"""
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, check=True)
    lines = out.stdout.splitlines()
    assert lines[0] == "paper_2uav_decentral"
    assert {"central_q", "decentral_q", "vdn", "qmix"} <= set(lines[1].split())
    assert lines[2] == "agents.central_q.alpha_schedule="
    assert lines[3] == "submitit_slurm"
    assert "config=" not in lines[4]  # another script's arguments are left to bash
