"""The built-in user models: the paper's static clusters, moving clusters, time-varying presence.

* ``static`` (``UserModel``, the default): rectangular clusters or a per-cell ``prob_map``; each
  candidate cell holds a user each slot independently with its probability (the paper).
* ``moving`` (``MovingUsers``): the clusters' rectangles move over the grid, by random waypoint
  (each heads for a uniformly random position, ``speed`` cells per move, then picks another) or
  by drift (a constant velocity, bouncing off the edges); users are drawn each slot inside the
  rectangles where they are. Every episode starts from the configured rectangles.
* ``time_varying`` (``TimeVaryingUsers``): the static model with every probability scaled in
  slot ``t`` by ``profile[t % len(profile)]`` (e.g. a daily profile, one entry per slot), and
  optionally each cluster's by a profile of its own (``cluster_profiles``: demand that moves
  between clusters over the day).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import torch
from pydantic import Field, model_validator

from deepnoma.scenario.base import (
    Section,
    StaticPart,
    UserModelBase,
    UserPart,
    presence_thresholds,
)
from deepnoma.scenario.registry import USER_MODELS, register_user_model

__all__ = [
    "Cluster",
    "MovingPart",
    "MovingUsers",
    "TimeVaryingPart",
    "TimeVaryingUsers",
    "UserModel",
]

Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Cell = Annotated[list[int], Field(min_length=2, max_length=2)]
_LOW63 = 2**63 - 1
MAX_MOVING_CLUSTERS = 16
"""Most clusters ``MovingUsers`` moves (its table of covering sets has ``2^K`` entries)."""


class Cluster(Section):
    """A rectangle of cells where a user appears each slot with probability ``p``.

    Attributes:
        x: Inclusive 1-based range ``[x_min, x_max]``.
        y: Inclusive 1-based range ``[y_min, y_max]``.
        p: Per-cell, per-slot presence probability.
    """

    x: Cell
    y: Cell
    p: Probability = 0.7

    @model_validator(mode="after")
    def _ordered(self) -> Cluster:
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name}=[{lo}, {hi}] is empty: write it as [min, max]")
        return self


@register_user_model
class UserModel(UserModelBase):
    """Where users appear: a list of clusters, or a full per-cell probability map (not both).

    The paper's static model (``model: static``, the default when ``model`` is not given),
    and the base of every user model: a custom model subclasses it (its ``clusters`` and
    ``prob_map`` may go unused: a subclass that overrides ``probability_map`` is not asked for
    them), so that every saved config holds the same keys.

    Attributes:
        model: ``"static"``.
        clusters: Rectangular clusters, each with its own presence probability.
        prob_map: ``Nx`` rows of ``Ny`` probabilities; ``prob_map[x-1][y-1]`` is cell (x, y).
    """

    model: Literal["static"] = "static"
    clusters: list[Cluster] = Field(default_factory=list)
    prob_map: list[list[Probability]] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> UserModel:
        if self.prob_map is not None and self.clusters:
            raise ValueError("give either `clusters` or `prob_map`, not both")
        if type(self).probability_map is not UserModel.probability_map:
            return self  # a custom model with its own map: clusters and prob_map unused
        if self.prob_map is None and not any(c.p > 0 for c in self.clusters):
            got = "no clusters" if not self.clusters else "every cluster at p=0"
            raise ValueError(
                f"no user can ever appear ({got}): give a cluster with p > 0, e.g. "
                "clusters=[{x: [2, 4], y: [2, 4], p: 0.7}], or a prob_map"
            )
        if self.prob_map is not None and not any(p > 0 for row in self.prob_map for p in row):
            raise ValueError("no user can ever appear: give prob_map a cell with p > 0")
        return self

    def probability_map(self, nx: int, ny: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """``[Nx, Ny]`` per-cell presence probability (slot 0 for the dynamic subclasses)."""
        if self.prob_map is not None:
            return torch.tensor(self.prob_map, dtype=dtype)
        pmap = torch.zeros(nx, ny, dtype=dtype)
        for c in self.clusters:
            pmap[c.x[0] - 1 : c.x[1], c.y[0] - 1 : c.y[1]] = c.p
        return pmap


USER_MODELS.base = UserModel


@register_user_model
class MovingUsers(UserModel):
    """Clusters whose rectangles move: random waypoint or drift (``model: moving``).

    The rectangles keep their size and probability and move by whole cells, staying on the
    grid; a cell covered by several clusters at once holds a user with probability
    ``1 - prod(1 - p_k)``. Users may then appear in any cell, so the candidate cells are the
    whole grid (``C = Nx * Ny``).

    Attributes:
        model: ``"moving"``.
        motion: ``"waypoint"`` (random waypoint, from the simulator's generator) or ``"drift"``
            (constant ``velocity``, reflected at the edges; no randomness).
        speed: Cells a waypoint cluster moves per move along each axis (at most).
        move_every: Clusters move once every this many slots (1: every slot).
        velocity: Drift only: ``[dx, dy]`` cells per move for each cluster; ``[1, 0]`` each
            when None.
    """

    model: Literal["moving"] = "moving"  # type: ignore[assignment]
    motion: Literal["waypoint", "drift"] = "waypoint"
    speed: int = Field(1, ge=1, le=1000)
    move_every: int = Field(1, ge=1, le=10**6)
    velocity: list[Cell] | None = None

    @model_validator(mode="after")
    def _movable(self) -> MovingUsers:
        if self.prob_map is not None:
            raise ValueError("model=moving moves clusters: give `clusters`, not a prob_map")
        if len(self.clusters) > MAX_MOVING_CLUSTERS:
            raise ValueError(
                f"model=moving moves at most {MAX_MOVING_CLUSTERS} clusters (a cell's covering "
                f"clusters are the bits of a code), got {len(self.clusters)}"
            )
        if self.velocity is not None:
            if self.motion != "drift":
                raise ValueError("velocity applies to motion=drift only")
            if len(self.velocity) != len(self.clusters):
                raise ValueError(
                    f"velocity gives {len(self.velocity)} [dx, dy] pairs for "
                    f"{len(self.clusters)} clusters: give one per cluster"
                )
        return self

    @property
    def is_static(self) -> bool:
        """False: the presence probabilities change from slot to slot."""
        return False

    def build(self, nx: int, ny: int, batch_size: int, device: torch.device) -> UserPart:
        """The batched part of ``batch_size`` copies."""
        return MovingPart(self, nx, ny, batch_size, device)


@register_user_model
class TimeVaryingUsers(UserModel):
    """The static model with presence scaled per slot by a profile (``model: time_varying``).

    In slot ``t`` of an episode (``t = 0`` the first) every probability is multiplied by
    ``profile[t % len(profile)]``: a daily profile of 24 hourly values, for instance, with one
    slot an hour. With ``cluster_profiles`` the cells of cluster ``k`` are multiplied, in
    addition, by ``cluster_profiles[k][t % L]``, so demand can move from one cluster to
    another over the day. The candidate cells are those of the static model.

    Attributes:
        model: ``"time_varying"``.
        profile: Factors in [0, 1] applied to every cell, at least one above 0.
        cluster_profiles: None, or one list of factors in [0, 1] per cluster, all of one
            length ``L``; with ``profile`` of another length the pattern repeats every
            ``lcm(len(profile), L)`` slots.
    """

    model: Literal["time_varying"] = "time_varying"  # type: ignore[assignment]
    profile: list[Probability] = Field(min_length=1, max_length=10**6)
    cluster_profiles: list[list[Probability]] | None = None

    @model_validator(mode="after")
    def _some_presence(self) -> TimeVaryingUsers:
        if not any(f > 0 for f in self.profile):
            raise ValueError("profile is zero in every slot: no user would ever appear")
        rows = self.cluster_profiles
        if rows is None:
            return self
        if self.prob_map is not None or len(rows) != len(self.clusters):
            given = "a prob_map" if self.prob_map is not None else f"{len(self.clusters)} clusters"
            raise ValueError(
                f"cluster_profiles gives {len(rows)} profiles for {given}: give one list of "
                "factors per cluster (or drop cluster_profiles)"
            )
        lengths = sorted({len(r) for r in rows})
        if lengths[0] == 0 or len(lengths) > 1:
            raise ValueError(
                f"cluster_profiles have lengths {lengths}: give every cluster a profile of the "
                "same length >= 1 (one factor per slot)"
            )
        period = math.lcm(len(self.profile), lengths[0])
        if period > 10**6:
            raise ValueError(
                f"profile ({len(self.profile)} slots) and cluster_profiles ({lengths[0]}) repeat "
                f"every {period} slots, above 10^6: give them lengths with a small common multiple"
            )
        return self

    def slot_factors(self, nx: int, ny: int) -> torch.Tensor:
        """``[P, Nx, Ny]`` float64 factor of each cell in each slot of the period ``P``."""
        base = torch.tensor(self.profile, dtype=torch.float64)
        if self.cluster_profiles is None:
            return base[:, None, None].expand(-1, nx, ny)
        rows = torch.tensor(self.cluster_profiles, dtype=torch.float64)  # [K, L]
        period = math.lcm(base.shape[0], rows.shape[1])
        t = torch.arange(period)
        factors = base[t % base.shape[0]][:, None, None].repeat(1, nx, ny)
        for k, c in enumerate(self.clusters):
            cells = (slice(None), slice(c.x[0] - 1, c.x[1]), slice(c.y[0] - 1, c.y[1]))
            factors[cells] = (base[t % base.shape[0]] * rows[k, t % rows.shape[1]])[:, None, None]
        return factors

    @property
    def is_static(self) -> bool:
        """False: the presence probabilities change from slot to slot."""
        return False

    def build(self, nx: int, ny: int, batch_size: int, device: torch.device) -> UserPart:
        """The batched part of ``batch_size`` copies."""
        return TimeVaryingPart(self, nx, ny, batch_size, device)


class TimeVaryingPart(StaticPart):
    """Batched part of ``TimeVaryingUsers``: a ``[P, C]`` table of thresholds, one row a slot."""

    static = False

    def __init__(
        self, cfg: TimeVaryingUsers, nx: int, ny: int, batch_size: int, device: torch.device
    ) -> None:
        super().__init__(cfg.probability_map(nx, ny), batch_size, device)
        factor = cfg.slot_factors(nx, ny).reshape(-1, nx * ny).to(device)
        self.table = factor[:, self.candidate_index] * self.prob  # [P, C]
        self._table_thresholds = presence_thresholds(self.table)

    def probability(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` float64 presence probability of slot ``slot`` (``[B]``) of each copy."""
        return self.table[slot % self.table.shape[0]]

    def thresholds(self, slot: torch.Tensor) -> torch.Tensor:
        """int32 draw thresholds of slot ``slot`` (``[B]``); see ``UserPart.thresholds``."""
        return self._table_thresholds[slot % self.table.shape[0]]

    def support(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` bool: False in a slot whose profile factor is 0 (no user at all)."""
        return self.table[slot % self.table.shape[0]] > 0


class MovingPart(UserPart):
    """Batched part of ``MovingUsers``: every copy's rectangle offsets, targets and velocities.

    State (per copy b and cluster k): ``offset [B, K, 2]`` the 0-based lower corner of the
    rectangle, ``target [B, K, 2]`` its waypoint, ``velocity [B, K, 2]`` its drift, and
    ``clock [B]`` the slots since the episode began.
    """

    static = False

    def __init__(
        self, cfg: MovingUsers, nx: int, ny: int, batch_size: int, device: torch.device
    ) -> None:
        super().__init__(batch_size, device)
        self.cfg = cfg
        k = len(cfg.clusters)
        lo = torch.tensor([[c.x[0] - 1, c.y[0] - 1] for c in cfg.clusters], device=device)
        size = torch.tensor(
            [[c.x[1] - c.x[0] + 1, c.y[1] - c.y[0] + 1] for c in cfg.clusters], device=device
        )
        self.size = size  # [K, 2]
        self.limit = torch.tensor([nx, ny], device=device) - size  # [K, 2] largest offset
        self.p = torch.tensor([c.p for c in cfg.clusters], dtype=torch.float64, device=device)
        self.initial = lo
        vel = [[1, 0]] * k if cfg.velocity is None else cfg.velocity
        self.initial_velocity = torch.tensor(vel, dtype=torch.long, device=device).view(k, 2)
        self.n_words = 2 * k if cfg.motion == "waypoint" else 0
        self.candidate_index = torch.arange(nx * ny, device=device)
        self._xs = torch.arange(nx, device=device)  # 0-based columns and rows
        self._ys = torch.arange(ny, device=device)
        self._bit = 2 ** torch.arange(k, device=device)  # [K] cluster k is bit k of a cell code
        # The probability of every set of covering clusters (a cell's code): one cluster gives
        # its p exactly, several combine independent users, 1 - prod(1 - p_k); no cluster, 0.
        codes = torch.arange(2**k, device=device)
        members = (codes.unsqueeze(-1) & self._bit) > 0  # [2^K, K]
        absent = torch.where(members, 1.0 - self.p, torch.ones_like(self.p)).prod(-1)
        single = (members * self.p).sum(-1)
        self._code_prob = torch.where(members.sum(-1) > 1, 1.0 - absent, single)  # [2^K]
        self._code_thresholds = presence_thresholds(self._code_prob)
        self.offset = lo.expand(batch_size, k, 2).clone()
        self.target = self.offset.clone()
        self.velocity = self.initial_velocity.expand(batch_size, k, 2).clone()
        self.clock = torch.zeros(batch_size, dtype=torch.long, device=device)

    def codes(self) -> torch.Tensor:
        """``[B, G]`` int64 code of every cell: bit k set where cluster k covers it now."""
        # Separable: a rectangle covers cell (x, y) iff it covers column x and row y, so the
        # code is the AND of a column code and a row code.
        rel_x = self._xs - self.offset[..., :1]  # [B, K, Nx]
        rel_y = self._ys - self.offset[..., 1:]  # [B, K, Ny]
        in_x = (rel_x >= 0) & (rel_x < self.size[:, :1])
        in_y = (rel_y >= 0) & (rel_y < self.size[:, 1:])
        bit = self._bit.view(1, -1, 1)
        cols = (in_x * bit).sum(1)  # [B, Nx]
        rows = (in_y * bit).sum(1)  # [B, Ny]
        return (cols.unsqueeze(-1) & rows.unsqueeze(-2)).view(self.batch_size, -1)

    def probability(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` float64 presence probability of slot ``slot`` (``[B]``) of each copy."""
        return self._code_prob[self.codes()]

    def thresholds(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` int32 draw thresholds of slot ``slot``, from a table per cell code."""
        return self._code_thresholds[self.codes()]

    def support(self, slot: torch.Tensor) -> torch.Tensor:
        """``[B, C]`` bool cells some cluster covers: nowhere else can a user appear."""
        return self.codes() > 0

    def reset(self, rows: torch.Tensor) -> None:
        """Return ``rows`` (``[B]`` bool) to the configured rectangles, velocities and clock."""
        r = rows.view(-1, 1, 1)
        self.offset = torch.where(r, self.initial, self.offset)
        self.target = torch.where(r, self.initial, self.target)
        self.velocity = torch.where(r, self.initial_velocity, self.velocity)
        self.clock = torch.where(rows, 0, self.clock)

    def advance(self, words: torch.Tensor | None, active: torch.Tensor | None) -> None:
        """Move the clusters of the active rows; see ``UserPart.advance``."""
        step = torch.ones_like(self.clock) if active is None else active.long()
        self.clock = self.clock + step
        moving = ((step > 0) & (self.clock % self.cfg.move_every == 0)).view(-1, 1, 1)
        if self.cfg.motion == "waypoint":
            assert words is not None
            picks = (words.view(self.batch_size, -1, 2) & _LOW63) % (self.limit + 1)
            arrived = (self.offset == self.target).all(-1, keepdim=True)
            target = torch.where(moving & arrived, picks, self.target)
            delta = (target - self.offset).clamp(-self.cfg.speed, self.cfg.speed)
            self.target = target
            self.offset = torch.where(moving, self.offset + delta, self.offset)
        else:
            nxt = self.offset + self.velocity
            vel = self.velocity
            over, under = nxt > self.limit, nxt < 0
            nxt = torch.where(over, 2 * self.limit - nxt, torch.where(under, -nxt, nxt))
            vel = torch.where(over | under, -vel, vel)
            # A velocity longer than the free span still ends on the grid.
            nxt = torch.minimum(nxt.clamp(min=0), self.limit)
            self.offset = torch.where(moving, nxt, self.offset)
            self.velocity = torch.where(moving, vel, self.velocity)

    def get_state(self) -> dict[str, Any]:
        """Offsets, targets, velocities and clock (tensors), for checkpoints."""
        return {
            "offset": self.offset.clone(),
            "target": self.target.clone(),
            "velocity": self.velocity.clone(),
            "clock": self.clock.clone(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore ``get_state``'s result (same B and clusters)."""
        for key in ("offset", "target", "velocity", "clock"):
            value = state[key].to(self.device).clone()
            if value.shape != getattr(self, key).shape:
                raise ValueError(
                    f"moving-users state {key} has shape {list(value.shape)}, expected "
                    f"{list(getattr(self, key).shape)}"
                )
            setattr(self, key, value)
