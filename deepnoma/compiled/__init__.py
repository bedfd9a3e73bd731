"""The one-copy schedule of deepnoma's rules, compiled with numba: what a plain loop costs.

Stepping one env copy through torch pays several microseconds of dispatch per operation, for
a slot whose arithmetic is well under one (30 presence draws, an association over N UAVs, N
logarithms and a table update). The functions here are the same rules, scalar and compiled:

* ``deepnoma.compiled.streams``: the splitmix64 counter streams of the env's per-copy layout
  (``deepnoma.envs.simulator.counter_words``) and of ``deepnoma.agents.base.CounterStream``;
* ``deepnoma.compiled.world``: one copy's slot (moves, users, eq. (9)'s association, the rates
  and rewards of eqs. (7) and (20)) and its random starts;
* ``deepnoma.compiled.tabular``: the sequential Q-learning loops of ``central_q``,
  ``decentral_q`` and ``independent_q`` (steps 2.c.i-vii of the paper).

They are a different schedule of ``deepnoma.physics`` and of the learners' updates, not other
rules: each is tested equal to them bit for bit on CPU (``tests/test_compiled.py``), which
holds because one copy's torch operations run their scalar (non-vectorized) code paths, the
same C library functions the compiled code calls. numba is required for them;
``available()`` says whether it imports.
"""

from __future__ import annotations

import importlib.util

__all__ = ["available"]


def available() -> bool:
    """Whether numba can be imported (the compiled paths need it)."""
    return importlib.util.find_spec("numba") is not None
