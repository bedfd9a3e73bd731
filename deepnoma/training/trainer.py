"""The training loop: TorchRL collector batches in, learner updates, logs and checkpoints out.

A run folder holds ``config.yaml`` (the resolved config), ``tb/`` (TensorBoard events),
``checkpoint.pt`` (atomic, the latest), and at the end ``tables.pt``, ``curves.npz`` and
``metrics.json``. A killed run resumes from its checkpoint and, on CPU with the same seed,
ends bit-identical to an uninterrupted one: the checkpoint holds the learner (tables,
counters, exploration generator), the env (cells, slots, generator), the episode bookkeeping
and the counters, and every schedule is a function of the env steps collected.
"""

from __future__ import annotations

import json
import random
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from torchrl.collectors import Collector
from tqdm import tqdm

from deepnoma.agents import Agent, make_agent
from deepnoma.config import Config, ConfigError
from deepnoma.envs import UavNomaEnv
from deepnoma.evaluation.test_scenario import common_draws, run_test
from deepnoma.grid import state_number
from deepnoma.runtime import configure_threads, resolve_device
from deepnoma.training.checkpoint import atomic_save, load_checkpoint
from deepnoma.training.logger import RunLogger

__all__ = [
    "CHECKPOINT",
    "RunInterrupted",
    "Trainer",
    "new_run_dir",
    "read_run_config",
    "run_seeds",
]

CHECKPOINT = "checkpoint.pt"
_FORMAT = 1


def run_seeds(seed: int) -> tuple[int, int, int]:
    """The seeds of a run's env, exploration and torch global generators, from ``seed``."""
    env_seed, agent_seed, torch_seed = np.random.SeedSequence(seed).generate_state(3)
    return int(env_seed), int(agent_seed), int(torch_seed)


class RunInterrupted(RuntimeError):
    """Raised by ``Trainer.run(stop_after=...)``: simulates a crash right after a checkpoint."""


def new_run_dir(cfg: Config, base: str | Path = "runs") -> Path:
    """A fresh ``runs/<scenario>/<agent>/<time>_s<seed>`` folder (never shared by two runs)."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    root = Path(base) / cfg.scenario.name / cfg.agent
    root.mkdir(parents=True, exist_ok=True)
    for k in range(1000):
        path = root / f"{stamp}_s{cfg.seed}" if k == 0 else root / f"{stamp}-{k}_s{cfg.seed}"
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"cannot create a run folder under {root}")


def read_run_config(run_dir: str | Path) -> Config:
    """The resolved config a run was started with (``<run_dir>/config.yaml``).

    Raises:
        ConfigError: If the folder holds no readable config.
    """
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run_dir} is not a deepnoma run folder (no config.yaml)")
    from deepnoma.config import validate_config

    return validate_config(yaml.safe_load(path.read_text()), source=str(path))


@dataclass
class _Progress:
    """Counters and curves that a checkpoint carries."""

    frames: int = 0
    batches: int = 0
    wall_time: float = 0.0
    running_return: torch.Tensor | None = None
    running_collisions: torch.Tensor | None = None
    waves: list[list[float]] = field(default_factory=list)  # per wave: mean, min, max, collisions
    evals: list[list[float]] = field(default_factory=list)  # frames, wall, steady, final


class Trainer:
    """Trains ``cfg.agent`` on ``cfg.scenario`` into ``run_dir``.

    Args:
        cfg: The resolved config.
        run_dir: The run folder (created by ``new_run_dir``, or an existing one to resume).
    """

    def __init__(self, cfg: Config, run_dir: str | Path) -> None:
        problems = cfg.trainability_problems()
        if problems:
            raise ConfigError("cannot train this config:\n  " + "\n  ".join(problems))
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.device = resolve_device(cfg.runtime.device)
        configure_threads(cfg.runtime.threads)
        env_seed, agent_seed, torch_seed = run_seeds(cfg.seed)
        # Network initialization and replay sampling draw from torch's global generator; the
        # env and the exploration policies own theirs.
        torch.manual_seed(torch_seed)
        sequential = getattr(cfg.agent_config, "mode", "batched") == "sequential"
        self.steps_per_batch = 1 if sequential else cfg.train.steps_per_batch
        self.env = UavNomaEnv(
            cfg.scenario, batch_size=cfg.train.envs, device=self.device, seed=env_seed
        )
        self.agent: Agent = make_agent(cfg, self.env.sim, agent_seed)
        self.frames_per_batch = cfg.train.envs * self.steps_per_batch
        self.draws = common_draws(cfg.scenario, cfg.eval) if cfg.train.eval_every else None

    # ------------------------------------------------------------------ state
    def _checkpoint(self, p: _Progress) -> None:
        atomic_save(
            {
                "format": _FORMAT,
                "config": self.cfg.model_dump(),
                "progress": p.__dict__,
                "agent": self.agent.state_dict(),
                "env": self.env.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "numpy_rng": np.random.get_state(),
                "python_rng": random.getstate(),
            },
            self.run_dir / CHECKPOINT,
        )

    def _restore(self) -> _Progress:
        ckpt = load_checkpoint(self.run_dir / CHECKPOINT)
        if ckpt.get("format") != _FORMAT:
            raise ConfigError(f"{self.run_dir / CHECKPOINT} has an unknown format")
        saved = Config.model_validate(ckpt["config"])
        semantic = ("scenario", "agent", "agents", "seed")
        diff = [k for k in semantic if getattr(saved, k) != getattr(self.cfg, k)]
        for k in ("envs", "steps_per_batch"):
            if getattr(saved.train, k) != getattr(self.cfg.train, k):
                diff.append(f"train.{k}")
        if diff:
            raise ConfigError(
                f"cannot resume {self.run_dir}: the config differs in {', '.join(diff)}; "
                "resume with the run's own config.yaml (only budgets, logging, runtime change)"
            )
        self.agent.load_state_dict(ckpt["agent"])
        self.env.load_state_dict(ckpt["env"])
        torch.set_rng_state(ckpt["torch_rng"])
        np.random.set_state(ckpt["numpy_rng"])
        random.setstate(ckpt["python_rng"])
        return _Progress(**ckpt["progress"])

    # ------------------------------------------------------------------ loop
    def _episodes(self, p: _Progress, batch: Any) -> None:
        """Accumulate returns per copy; record a wave when the copies' episodes end."""
        reward = batch["next", "reward"][..., 0].double()  # [B, T]
        done = batch["next", "done"][..., 0]
        collision = batch["next", "collision"]
        for t in range(reward.shape[1]):
            p.running_return += reward[:, t]
            p.running_collisions += collision[:, t].long()
            ended = done[:, t]
            if ended.any():
                r = p.running_return[ended]
                c = p.running_collisions[ended].double()
                p.waves.append([r.mean().item(), r.min().item(), r.max().item(), c.mean().item()])
                p.running_return[ended] = 0.0
                p.running_collisions[ended] = 0

    def evaluate(self) -> tuple[float, float, list[list[int]]]:
        """The test scenario with the current greedy policy: steady, last-slot, final cells."""
        result = run_test(self.agent.greedy_policy(), self.cfg.scenario, self.cfg.eval, self.draws)
        return result.steady_state, float(result.expected[-1]), result.cells[-1].tolist()

    def run(self, resume: bool = False, stop_after: int | None = None) -> dict[str, Any]:
        """Train until ``train.total_frames`` env steps; returns the final metrics.

        Args:
            resume: Continue from ``<run_dir>/checkpoint.pt``.
            stop_after: Raise ``RunInterrupted`` right after the checkpoint of this batch (a
                crash, for tests).

        Returns:
            The content of ``metrics.json``.
        """
        cfg, t = self.cfg, self.cfg.train
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(), sort_keys=False))
        # The collector runs the policy once to learn its outputs: keep that call from
        # consuming the exploration stream, so the run draws exactly what its seed gives.
        generator = getattr(self.agent.policy, "generator", None)
        before = generator.get_state() if generator is not None else None
        collector = Collector(
            self.env,
            self.agent.policy,
            frames_per_batch=self.frames_per_batch,
            total_frames=-1,
            track_traj_ids=False,
            auto_register_policy_transforms=False,
        )
        if generator is not None:
            generator.set_state(before)
        if resume:
            p = self._restore()
            # The restored env continues its episodes on this reset (see UavNomaEnv).
            collector.reset()
        else:
            b = cfg.train.envs
            p = _Progress(
                running_return=torch.zeros(b, dtype=torch.float64),
                running_collisions=torch.zeros(b, dtype=torch.long),
            )
        logger = RunLogger(str(self.run_dir), purge_step=p.frames)
        if not resume:
            logger.log_config(cfg.model_dump())
        bar = tqdm(
            total=t.total_frames,
            initial=min(p.frames, t.total_frames),
            disable=not t.progress,
            unit="step",
            unit_scale=True,
            desc=f"{cfg.scenario.name}/{cfg.agent} s{cfg.seed}",
        )
        batches = iter(collector)
        frames_at_log, time_at_log = p.frames, time.perf_counter()
        try:
            while p.frames < t.total_frames:
                start = time.perf_counter()
                schedule = self.agent.set_progress(p.frames)
                batch = next(batches)
                collected = time.perf_counter()
                metrics = self.agent.update(batch)
                p.wall_time += time.perf_counter() - start
                p.frames += batch.numel()
                p.batches += 1
                self._episodes(p, batch)
                bar.update(batch.numel())
                if p.batches % t.log_every == 0 or p.frames >= t.total_frames:
                    now = time.perf_counter()
                    rate = (p.frames - frames_at_log) / max(now - time_at_log, 1e-9)
                    frames_at_log, time_at_log = p.frames, now
                    logs = {f"train/{k}": v for k, v in {**schedule, **metrics}.items()}
                    logs["train/slot_sum_rate"] = batch["next", "sum_rate"].double().mean().item()
                    logs["perf/env_steps_per_s"] = rate
                    logs["perf/updates_per_s"] = batch.numel() / max(now - collected, 1e-9)
                    if p.waves:
                        logs["train/episode_return"] = p.waves[-1][0]
                        logs["train/collisions_per_episode"] = p.waves[-1][3]
                        bar.set_postfix(
                            ret=f"{p.waves[-1][0]:.1f}", eps=f"{schedule['epsilon']:.2f}"
                        )
                    logger.log_scalars(logs, p.frames)
                if t.eval_every and (p.batches % t.eval_every == 0 or p.frames >= t.total_frames):
                    steady, last, _ = self.evaluate()
                    p.evals.append([p.frames, p.wall_time, steady, last])
                    logger.log_scalars(
                        {"eval/test_steady_sum_rate": steady, "eval/test_last_slot_sum_rate": last},
                        p.frames,
                    )
                if p.batches % t.checkpoint_every == 0 or p.frames >= t.total_frames:
                    self._checkpoint(p)
                if stop_after is not None and p.batches >= stop_after:
                    raise RunInterrupted(f"stopped after batch {p.batches} (checkpoint written)")
        finally:
            bar.close()
            logger.close()
            collector.shutdown()
        return self._finish(p)

    def _finish(self, p: _Progress) -> dict[str, Any]:
        steady, last, cells = self.evaluate()
        ny = self.cfg.scenario.grid.ny
        torch.save(
            {k: v.clone() for k, v in self.agent.tables().items()}, self.run_dir / "tables.pt"
        )
        waves = np.asarray(p.waves, dtype=np.float64).reshape(-1, 4)
        evals = np.asarray(p.evals, dtype=np.float64).reshape(-1, 4)
        np.savez(
            self.run_dir / "curves.npz",
            episode=np.arange(1, len(waves) + 1),
            episode_return=waves[:, 0],
            episode_return_min=waves[:, 1],
            episode_return_max=waves[:, 2],
            collisions=waves[:, 3],
            eval_frames=evals[:, 0],
            eval_wall_time=evals[:, 1],
            eval_steady=evals[:, 2],
            eval_last=evals[:, 3],
        )
        metrics = {
            "scenario": self.cfg.scenario.name,
            "agent": self.cfg.agent,
            "seed": self.cfg.seed,
            "env_steps": p.frames,
            "batches": p.batches,
            "wall_time_s": p.wall_time,
            "env_steps_per_s": p.frames / max(p.wall_time, 1e-9),
            "episodes": len(waves) * self.cfg.train.envs,
            "last_episode_return": float(waves[-1, 0]) if len(waves) else None,
            "test_steady_sum_rate": steady,
            "test_last_slot_sum_rate": last,
            "test_final_cells": cells,
            "test_final_states": state_number(torch.tensor(cells), ny).tolist(),
            "complete": True,
        }
        (self.run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
        return metrics
