"""Roll out the masked random policy on a scenario and print the mean sum-rate per slot.

    python -m deepnoma.random_rollout                      # the paper's scenario
    python -m deepnoma.random_rollout config=n4_uav steps=400 batch=512

Arguments are ``key=value``: ``config`` (preset name), ``steps`` (slots per copy), ``batch``
(copies stepped together) and any config override such as ``seed=3`` or ``scenario.hover=true``.
"""

from __future__ import annotations

import time

import torch

from deepnoma.cli import CliError, main_guard, split_args
from deepnoma.config import DEFAULT_PRESET, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.progress import progress_bar
from deepnoma.runtime import configure_threads, resolve_device

__all__ = ["main"]


def _positive(key: str, value: str) -> int:
    if not value.isdigit() or int(value) < 1:
        raise CliError(f"{key}={value!r}: must be a positive integer, e.g. {key}=100")
    return int(value)


def main(argv: list[str]) -> int:
    """Run the rollout on ``argv`` (the arguments after the program name); returns 0.

    Raises:
        CliError: For a positional argument or a ``steps``/``batch`` that is not a positive
            integer.
        ConfigError: For a bad preset or config override.
    """
    selected, overrides, positional = split_args(argv, ("config", "steps", "batch"))
    if positional:
        raise CliError(f"unexpected argument {positional[0]!r}: every argument is key=value")
    steps = _positive("steps", selected.get("steps", "200"))
    batch = _positive("batch", selected.get("batch", "256"))
    cfg = load_config(selected.get("config", DEFAULT_PRESET), overrides)
    device = resolve_device(cfg.runtime.device)
    configure_threads(cfg.runtime.threads)
    env = UavNomaEnv(cfg.scenario, batch_size=batch, device=device, seed=cfg.seed)
    policy = MaskedRandomPolicy(cfg.seed, device)
    td = env.reset()
    total_rate = torch.zeros((), dtype=torch.float64)
    total_reward = torch.zeros((), dtype=torch.float64)
    collisions = 0
    start = time.perf_counter()
    bar = progress_bar(steps, f"{cfg.scenario.name} random rollout", unit="slot", unit_scale=False)
    for _ in range(steps):
        out, td = env.step_and_maybe_reset(policy(td))
        nxt = out["next"]
        total_rate += nxt["sum_rate"].double().sum()
        total_reward += nxt["reward"].double().sum()
        collisions += int(nxt["collision"].sum())
        bar.update()
    bar.close()
    seconds = time.perf_counter() - start
    frames = steps * batch
    print(
        f"scenario {cfg.scenario.name}: {cfg.scenario.n_uavs} UAVs, "
        f"{cfg.scenario.grid.nx}x{cfg.scenario.grid.ny} grid, masked random policy"
    )
    print(f"mean sum-rate per slot: {total_rate.item() / frames:.3f} bit/s/Hz")
    print(f"mean reward per slot (eq. 7): {total_reward.item() / frames:.3f}")
    print(f"collision slots: {collisions / frames:.2%}")
    print(f"{frames:,} env steps in {seconds:.2f} s ({frames / seconds:,.0f} steps/s)")
    return 0


if __name__ == "__main__":
    main_guard(main, __doc__ or "")
