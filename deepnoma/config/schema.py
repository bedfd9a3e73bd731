"""The typed schema of every deepnoma config; presets in ``configs/*.yaml`` are instances of it.

Each section is a frozen, strict pydantic model: unknown keys, wrong types and impossible values
are rejected with the key path before anything runs (``deepnoma.config.load_config`` turns those
errors into one readable message).
"""

from __future__ import annotations

from typing import Annotated

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from deepnoma.physics import ChannelParams

__all__ = [
    "Cluster",
    "Config",
    "GridConfig",
    "RuntimeConfig",
    "ScenarioConfig",
    "UserModel",
]

Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Cell = Annotated[list[int], Field(min_length=2, max_length=2)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class GridConfig(_Section):
    """Grid size, eq. (2).

    Attributes:
        nx: Cells along x.
        ny: Cells along y.
    """

    nx: int = Field(20, gt=0)
    ny: int = Field(10, gt=0)

    @property
    def n_cells(self) -> int:
        """Number of cells ``Nx * Ny``."""
        return self.nx * self.ny


class Cluster(_Section):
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


class UserModel(_Section):
    """Where users appear: a list of clusters, or a full per-cell probability map (not both).

    Attributes:
        clusters: Rectangular clusters, each with its own presence probability.
        prob_map: ``Nx`` rows of ``Ny`` probabilities; ``prob_map[x-1][y-1]`` is cell (x, y).
    """

    clusters: list[Cluster] = Field(default_factory=list)
    prob_map: list[list[Probability]] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> UserModel:
        if self.prob_map is not None and self.clusters:
            raise ValueError("give either `clusters` or `prob_map`, not both")
        return self


class ScenarioConfig(_Section):
    """One uplink NOMA scenario: grid, channel, users, UAVs and episodes.

    Attributes:
        name: Label used in run folders and plots.
        grid: Grid size.
        n_uavs: Number of UAVs N.
        channel: Channel and penalty parameters (eqs. 7-11, 20).
        users: User presence model.
        hover: Add a fifth "hover" action (the paper has only the four moves).
        episode_length: Slots per episode; episodes end by truncation only (continuing task).
        start: Fixed start cells, one ``[x, y]`` per UAV; random distinct cells when None.
        test_start: Start cells of the evaluation scenario (the paper: UAVs on the right edge).
    """

    name: str = "paper_2uav"
    grid: GridConfig = Field(default_factory=GridConfig)
    n_uavs: int = Field(2, gt=0)
    channel: ChannelParams = Field(default_factory=ChannelParams)
    users: UserModel = Field(default_factory=UserModel)
    hover: bool = False
    episode_length: int = Field(40, gt=0)
    start: list[Cell] | None = None
    test_start: list[Cell] | None = None

    @property
    def n_actions(self) -> int:
        """Actions per UAV: 4 moves, plus hover if enabled."""
        return 5 if self.hover else 4

    @model_validator(mode="after")
    def _fits_grid(self) -> ScenarioConfig:
        nx, ny = self.grid.nx, self.grid.ny
        if self.n_uavs > self.grid.n_cells:
            raise ValueError(
                f"n_uavs={self.n_uavs} is more than the {self.grid.n_cells} cells of the "
                f"{nx}x{ny} grid: UAVs need distinct cells"
            )
        seen: dict[tuple[int, int], int] = {}
        for i, c in enumerate(self.users.clusters):
            if not (1 <= c.x[0] and c.x[1] <= nx and 1 <= c.y[0] and c.y[1] <= ny):
                raise ValueError(
                    f"users.clusters.{i} (x={c.x}, y={c.y}) lies off the {nx}x{ny} grid: "
                    f"x must be within [1, {nx}] and y within [1, {ny}]"
                )
            for x in range(c.x[0], c.x[1] + 1):
                for y in range(c.y[0], c.y[1] + 1):
                    if (x, y) in seen:
                        raise ValueError(
                            f"users.clusters.{i} overlaps users.clusters.{seen[(x, y)]} at cell "
                            f"({x}, {y}): a cell holds at most one user, clusters must not overlap"
                        )
                    seen[(x, y)] = i
        pm = self.users.prob_map
        if pm is not None and (len(pm) != nx or any(len(row) != ny for row in pm)):
            shape = f"{len(pm)}x{sorted({len(r) for r in pm})}"
            raise ValueError(f"users.prob_map has shape {shape}; it must be {nx} rows of {ny}")
        for key in ("start", "test_start"):
            cells = getattr(self, key)
            if cells is None:
                continue
            if len(cells) != self.n_uavs:
                raise ValueError(
                    f"{key} gives {len(cells)} cells for n_uavs={self.n_uavs}: give one per UAV"
                )
            for j, (x, y) in enumerate(cells):
                if not (1 <= x <= nx and 1 <= y <= ny):
                    raise ValueError(f"{key}.{j}=[{x}, {y}] is off the 1-based {nx}x{ny} grid")
            if len({tuple(c) for c in cells}) != len(cells):
                raise ValueError(
                    f"{key}={cells} puts two UAVs in one cell: start cells must differ"
                )
        return self

    def probability_map(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """Per-cell user presence probability, ``[Nx, Ny]`` with ``[x-1, y-1]`` for cell (x, y)."""
        if self.users.prob_map is not None:
            return torch.tensor(self.users.prob_map, dtype=dtype)
        pmap = torch.zeros(self.grid.nx, self.grid.ny, dtype=dtype)
        for c in self.users.clusters:
            pmap[c.x[0] - 1 : c.x[1], c.y[0] - 1 : c.y[1]] = c.p
        return pmap


class RuntimeConfig(_Section):
    """Where and how the computation runs.

    Attributes:
        threads: torch intra-op threads. 1 by default: small-tensor env stepping stalls with 2
            threads on a 2-core machine (measured 30x slower); see the README before raising it.
        device: torch device of the env and learners ("cpu", "cuda", "cuda:1", ...).
    """

    threads: int = Field(1, gt=0)
    device: str = "cpu"


class Config(_Section):
    """A whole deepnoma config: what ``configs/<preset>.yaml`` plus overrides resolve to.

    Attributes:
        scenario: The scenario.
        runtime: Threads and device.
        seed: Seed of every random stream of a run.
    """

    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)
    seed: int = Field(0, ge=0)
