"""A finished run's learner, restored, and its greedy policy over every joint state.

``evaluate.py`` scores finished runs through ``restore_learner``; a prediction learner whose
target is a run's greedy policy (``agents.<learner>.target_run``) reads that policy through
``run_greedy_actions``. The learner is built by name from the registry
(``deepnoma.agents.registry``), so this module imports no learner itself.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase

from deepnoma.actions import joint_actions
from deepnoma.agents.base import Agent
from deepnoma.agents.registry import make_agent
from deepnoma.config.schema import Config, ScenarioConfig
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.errors import CheckpointError, ConfigError
from deepnoma.oracles.value_iteration import joint_states
from deepnoma.training.run_dir import RunDir

__all__ = [
    "RestoredLearner",
    "policy_joint_actions",
    "restore_learner",
    "run_greedy_actions",
    "run_greedy_policy",
]


@dataclass
class RestoredLearner:
    """A finished run's config, metrics and learner at the checkpoint its metrics came from."""

    run: RunDir
    cfg: Config
    agent: Agent
    metrics: dict[str, Any]


def restore_learner(path: str | Path) -> RestoredLearner:
    """The learner of a finished run folder written by ``train.py``, with its final weights.

    The learner is restored from the checkpoint its ``metrics.json`` was computed from, so the
    scored weights and the reported training metrics come from the same point.

    Raises:
        RunDirError: If the folder is not a run, the run has not finished (or was resumed past
            its metrics), or one of its files is damaged.
        CheckpointError: If its final checkpoint cannot be read or does not fit the config.
    """
    run = RunDir(path)
    cfg = run.read_config()
    metrics, payload, _ = run.read_final()
    agent = make_agent(cfg, NomaSimulator(cfg.scenario, batch_size=1), seed=0)
    try:
        agent.load_state_dict(payload["agent"])
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise CheckpointError(
            f"{run.final_checkpoint()} does not fit the run's config ({type(exc).__name__}: {exc})"
        ) from None
    return RestoredLearner(run, cfg, agent, metrics)


def policy_joint_actions(policy: TensorDictModuleBase, scenario: ScenarioConfig) -> torch.Tensor:
    """The joint action ``policy`` takes in every joint state: ``[G^N]`` int64.

    Joint states and joint actions are numbered as in ``oracle_vi`` (UAV 0 most significant),
    so the result scores with ``compare_policy_to_optimal``. The policy sees each state as it
    would in an episode (every observation key of the env), so any learner's greedy policy
    works, tabular or not.

    Args:
        policy: Writes ``("agents", "action")`` from the env's observation keys.
        scenario: The scenario (small enough for ``G^N`` copies of the env).
    """
    cells = joint_states(NomaSimulator(scenario, batch_size=1))
    env = UavNomaEnv(scenario, batch_size=cells.shape[0])
    with torch.no_grad():
        actions = policy(env.observe(cells)).get(("agents", "action"))
    return joint_actions(actions.cpu(), env.sim.n_actions)


# (scenario, final checkpoint's sha256) -> [S] greedy joint actions, or the restored greedy
# policy: keyed on what they depend on, so a run finished again (new weights) or another
# scenario gets its own entry.
_GREEDY: dict[tuple[str, str], torch.Tensor] = {}
_POLICY: dict[tuple[str, str], TensorDictModuleBase] = {}
_GREEDY_KEEP = 8


def _run_key(path: str, scenario: ScenarioConfig) -> tuple[str, str]:
    folder = RunDir(path)
    if not (folder.path / RunDir.CONFIG).is_file():
        raise ConfigError(f"target_run={path} is not a run folder (no {RunDir.CONFIG})")
    checkpoint = folder.final_checkpoint()
    return scenario.model_dump_json(), hashlib.sha256(checkpoint.read_bytes()).hexdigest()


def run_greedy_policy(path: str, scenario: ScenarioConfig) -> tuple[TensorDictModuleBase, str]:
    """A finished run's learner's greedy policy, and the sha256 of the checkpoint it is from.

    The policy reads the observation keys of a ``UavNomaEnv`` of ``scenario`` (its
    ``observe``) and writes ``("agents", "action")``: it needs no table over the joint states.

    Raises:
        ConfigError: If ``path`` is not a run folder, is a run of another scenario, or of a
            prediction learner (which has no policy of its own).
    """
    key = _run_key(path, scenario)
    if key not in _POLICY:
        restored = restore_learner(path)
        if restored.cfg.scenario != scenario:
            raise ConfigError(
                f"target_run={path} is a run of scenario {restored.cfg.scenario.name!r} (or of "
                f"a different version of it), not of {scenario.name!r}: give a run of this "
                "scenario"
            )
        if restored.agent.kind != "control":
            raise ConfigError(
                f"target_run={path} is a run of agent={restored.cfg.agent}, a prediction "
                "learner that has no policy of its own: give a run of a control learner"
            )
        while len(_POLICY) >= _GREEDY_KEEP:
            _POLICY.pop(next(iter(_POLICY)))
        _POLICY[key] = restored.agent.greedy_policy()
    return _POLICY[key], key[1]


def run_greedy_actions(path: str, scenario: ScenarioConfig) -> torch.Tensor:
    """The greedy joint action of every joint state of a finished run's learner: ``[S]``.

    Raises:
        ConfigError: If ``path`` is not a run folder, is a run of another scenario, or of a
            prediction learner (which has no policy of its own).
    """
    key = _run_key(path, scenario)
    if key not in _GREEDY:
        policy, _ = run_greedy_policy(path, scenario)
        with torch.device("cpu"):
            greedy = policy_joint_actions(policy, scenario)
        while len(_GREEDY) >= _GREEDY_KEEP:
            _GREEDY.pop(next(iter(_GREEDY)))
        _GREEDY[key] = greedy
    return _GREEDY[key]
