"""One small cache of the exact targets and the Monte Carlo labels, keyed on their contents.

The joint MDP of paper_2uav takes tens of seconds, value iteration and the linear solves a few
more, and a Monte Carlo estimate's labels thousands of rollouts, so each is computed once per
process and kept in a small least-recently-used cache. A key is made of what the value depends
on (``content_digest`` of the scenario's config as JSON, the settings, the policies'
contents), never of an object's identity, so a stack of seeds (and a resumed run in the same
process) shares the entries.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, TypeVar

import torch

from deepnoma.config.schema import ScenarioConfig

__all__ = ["CACHE_SIZE", "cached", "clear_cache", "content_digest", "scenario_key"]

CACHE_SIZE = 64
"""Entries the cache keeps, all kinds together (the least recently used go first)."""

T = TypeVar("T")
_CACHE: OrderedDict[tuple[str, str], Any] = OrderedDict()


def cached(kind: str, key: str, make: Callable[[], T]) -> T:
    """``make()``, computed once per ``(kind, key)`` and kept while recently used."""
    found = _CACHE.get((kind, key))
    if found is None:
        # The oracles' tensors on the CPU, whatever the caller's default device.
        with torch.device("cpu"):
            found = make()
        _CACHE[(kind, key)] = found
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end((kind, key))
    return found


def clear_cache() -> None:
    """Forget every cached MDP, policy, problem, fixed point and label set (tests; memory)."""
    _CACHE.clear()


def content_digest(*parts: Any) -> str:
    """A SHA-256 digest of ``parts``: tensors by dtype, shape and bytes, the rest as JSON."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, torch.Tensor):
            h.update(str((part.dtype, tuple(part.shape))).encode())
            h.update(part.detach().cpu().contiguous().numpy().tobytes())
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"|")
    return h.hexdigest()


def scenario_key(scenario: ScenarioConfig) -> str:
    """What a scenario's cached values depend on: its config, as JSON."""
    return scenario.model_dump_json()
