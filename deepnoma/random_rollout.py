"""Roll out the masked random policy on a scenario and print the mean sum-rate per slot.

    python -m deepnoma.random_rollout                      # the paper's scenario
    python -m deepnoma.random_rollout config=n4_uav steps=400 batch=512

Arguments are ``key=value``: ``config`` (preset name), ``steps`` (slots per copy), ``batch``
(copies stepped together) and any config override such as ``seed=3`` or ``scenario.hover=true``.
"""

from __future__ import annotations

import sys
import time

import torch
from tqdm import tqdm

from deepnoma.config import DEFAULT_PRESET, ConfigError, load_config
from deepnoma.envs import UavNomaEnv
from deepnoma.policies import MaskedRandomPolicy
from deepnoma.runtime import configure_threads, resolve_device


def main(argv: list[str] | None = None) -> int:
    """Run the rollout; returns the process exit code (2 for bad arguments)."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    preset, steps, batch, overrides = DEFAULT_PRESET, 200, 256, []
    try:
        for arg in argv:
            key, _, value = arg.partition("=")
            if key == "config":
                preset = value
            elif key in ("steps", "batch"):
                if not value.isdigit() or int(value) < 1:
                    raise ConfigError(
                        f"{key}={value!r}: must be a positive integer, e.g. {key}=100"
                    )
                steps, batch = (int(value), batch) if key == "steps" else (steps, int(value))
            else:
                overrides.append(arg)
        cfg = load_config(preset, overrides)
        device = resolve_device(cfg.runtime.device)
    except (ConfigError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    configure_threads(cfg.runtime.threads)
    env = UavNomaEnv(cfg.scenario, batch_size=batch, device=device, seed=cfg.seed)
    policy = MaskedRandomPolicy(cfg.seed, device)
    td = env.reset()
    total_rate = torch.zeros((), dtype=torch.float64)
    total_reward = torch.zeros((), dtype=torch.float64)
    collisions = 0
    start = time.perf_counter()
    for _ in tqdm(range(steps), desc=f"{cfg.scenario.name} random rollout", unit="slot"):
        out, td = env.step_and_maybe_reset(policy(td))
        nxt = out["next"]
        total_rate += nxt["sum_rate"].double().sum()
        total_reward += nxt["reward"].double().sum()
        collisions += int(nxt["collision"].sum())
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
    sys.exit(main())
