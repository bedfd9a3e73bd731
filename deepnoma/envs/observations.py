"""What the faces observe of the UAV cells: positions, per-UAV observations, state, demand maps.

Every view is a function of the cells (``[B, N]`` 0-based flat indices) alone: gathered from
per-cell tables made once (``Observations``), or, for a large batch with few joint states, from
a table of every joint state's observations (the same values: copies of the same cells').
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from deepnoma import actions as J

__all__ = ["Observations", "observation_layout"]


def observation_layout(n_uavs: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """Where each entry of a UAV's observation comes from: ``[N, 2 + 3N]`` int64 sources.

    UAV i observes its own normalized position (2), every UAV's in index order (2N) and a
    one-hot id (N). Entry ``[i, k]`` names its source: ``s < 2N`` is coordinate ``s % 2`` of
    UAV ``s // 2``'s normalized cell, ``2N`` the value 0 and ``2N + 1`` the value 1. The one
    statement of the observation's layout: the torch builder and the compiled one-copy slot
    both gather by it.
    """
    n = n_uavs
    layout = torch.empty(n, 2 + 3 * n, dtype=torch.long, device=device)
    uav = torch.arange(n, device=device)
    layout[:, 0] = 2 * uav
    layout[:, 1] = 2 * uav + 1
    layout[:, 2 : 2 + 2 * n] = torch.arange(2 * n, device=device)
    layout[:, 2 + 2 * n :] = 2 * n + torch.eye(n, dtype=torch.long, device=device)
    return layout


class Observations:
    """The observation builders of one grid and N UAVs.

    Args:
        cells: ``[G, 2]`` int64 1-based cells in flat-index order (``grid.grid_cells``).
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        tabulate: Gather per-UAV observations by joint state from a table of every joint
            state's (made at first use); the caller decides (large batches, few joint states).

    Attributes:
        cells: ``[G, 2]`` int64 1-based cells.
        normalized_cells: ``[G, 2]`` float32 cells mapped to [0, 1] (cell (1, 1) to 0,
            (Nx, Ny) to 1; a 1-wide axis maps to 0).
        dim: Size of one UAV's observation, ``2 + 3N``.
        layout: ``[N, 2 + 3N]`` int64 where each entry of each UAV's observation comes from
            (``observation_layout``), read by ``of_cells`` and by the compiled one-copy slot.
        tabulated: Whether per-UAV observations come from the joint-state table.
        table: ``[G^N, N, 2 + 3N]`` observations of every joint state once made, else None.
    """

    def __init__(self, cells: torch.Tensor, nx: int, ny: int, n_uavs: int, tabulate: bool) -> None:
        dev = cells.device
        self.cells = cells
        self.nx, self.ny, self.n_uavs = nx, ny, n_uavs
        self.n_cells = nx * ny
        scale = torch.tensor([nx, ny], device=dev, dtype=torch.float32)
        self.normalized_cells = (cells - 1).float() / (scale - 1).clamp(min=1)
        self.layout = observation_layout(n_uavs, dev)
        self._constants = torch.tensor([0.0, 1.0], device=dev)  # sources 2N and 2N + 1
        self.dim = 2 + 3 * n_uavs
        self.tabulated = tabulate
        self.table: torch.Tensor | None = None

    def per_cell(self, table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """Rows of a per-cell ``[G, ...]`` table for UAVs at ``index [B, N]``: ``[B, N, ...]``."""
        rows = table.index_select(0, index.reshape(-1))
        return rows.view(*index.shape, *table.shape[1:])

    def positions(self, index: torch.Tensor) -> torch.Tensor:
        """``[B, N, 2]`` int64 1-based cells of UAVs at ``index``."""
        return self.per_cell(self.cells, index)

    def normalized_positions(self, index: torch.Tensor) -> torch.Tensor:
        """``[B, N, 2]`` float32 cells of UAVs at ``index``, mapped to [0, 1]."""
        return self.per_cell(self.normalized_cells, index)

    def global_state(self, index: torch.Tensor, own: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, 2N]`` normalized UAV positions ``(x_1, y_1, ..., x_N, y_N)`` in [0, 1].

        Args:
            index: ``[B, N]`` cells.
            own: ``normalized_positions(index)`` when already at hand.
        """
        own = self.normalized_positions(index) if own is None else own
        return own.reshape(index.shape[0], -1)

    def state_of(self, observations: torch.Tensor) -> torch.Tensor:
        """``global_state`` read off ``agent_observations`` ``[B, N, 2 + 3N]``: ``[B, 2N]``.

        Every UAV's observation holds all positions in index order, so the state is a copy of
        the first UAV's: the same values without a second gather.
        """
        return observations[:, 0, 2 : 2 + 2 * self.n_uavs].contiguous()

    def agent_observations(
        self,
        index: torch.Tensor,
        joint_index: Callable[[], torch.Tensor],
        own: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``[B, N, 2 + 3N]`` per-UAV observation in [0, 1] of UAVs at ``index``.

        Own normalized position (2), every UAV's normalized position in index order (2N) and
        a one-hot agent id (N). Decentralized UAVs know all positions (paper, section III).

        Args:
            index: ``[B, N]`` cells.
            joint_index: Gives the ``[B]`` joint state of ``index`` (asked only when tabulated).
            own: ``normalized_positions(index)`` when already at hand.
        """
        if own is None and self.tabulated:
            if self.table is None:
                self.table = self.of_cells(J.joint_states(self.n_cells, self.n_uavs, index.device))
            return self.table.index_select(0, joint_index())
        return self.of_cells(index, own)

    def of_cells(self, index: torch.Tensor, own: torch.Tensor | None = None) -> torch.Tensor:
        """``agent_observations`` of UAVs at cells ``index`` ``[R, N]``, made from the cells.

        Args:
            index: ``[R, N]`` cells.
            own: ``normalized_positions(index)`` when already at hand.

        Returns:
            ``[R, N, 2 + 3N]`` float32.
        """
        r, n = index.shape
        if own is None:
            own = self.normalized_cells.index_select(0, index.reshape(-1)).view(r, n, 2)
        # One gather by the layout writes the whole observation (copies only: the values are
        # those of the gathered cells, 0 and 1).
        source = torch.cat((own.reshape(r, 2 * n), self._constants.expand(r, 2)), dim=-1)
        return source.index_select(1, self.layout.view(-1)).view(r, n, self.dim)

    def demand_map(
        self, values: torch.Tensor | None, user_index: torch.Tensor, batch_size: int
    ) -> torch.Tensor:
        """``[B, Nx, Ny]`` float32 map of per-candidate values, ``[b, x-1, y-1]`` for (x, y).

        Args:
            values: ``[B, C]`` values of the candidate user cells (None: all zero).
            user_index: ``[C]`` flat cells of the candidates.
            batch_size: B.
        """
        b = batch_size
        grid = torch.zeros(b, self.n_cells, dtype=torch.float32, device=self.cells.device)
        if values is not None:
            grid[:, user_index] = values.to(torch.float32)
        return grid.view(b, self.nx, self.ny)
