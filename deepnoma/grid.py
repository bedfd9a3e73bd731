"""Grid geometry: cell numbering, moves and the move tables the env steps with.

Cells are 1-based ``(x, y)`` with ``x in 1..Nx`` (left to right) and ``y in 1..Ny`` (bottom to
top), eq. (2). The paper numbers them by the state number ``s = (x - 1) * Ny + y`` (so on the
20x10 grid cell (5, 5) is state 45 and (15, 5) is state 145). Internally deepnoma uses the 0-based
flat index ``i = s - 1``.
"""

from __future__ import annotations

import torch

__all__ = [
    "ACTION_NAMES",
    "DOWN",
    "HOVER",
    "LEFT",
    "MOVES",
    "RIGHT",
    "UP",
    "cell_from_index",
    "cell_from_state",
    "grid_cells",
    "index_of_cell",
    "move_tables",
    "state_number",
]

# The paper's four moves, in the order it lists them, plus an optional fifth "hover".
LEFT, UP, RIGHT, DOWN, HOVER = 0, 1, 2, 3, 4
ACTION_NAMES = ("left", "up", "right", "down", "hover")
MOVES = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]], dtype=torch.long)


def state_number(cells: torch.Tensor, ny: int) -> torch.Tensor:
    """Paper state number ``s = (x - 1) * Ny + y`` of ``[..., 2]`` 1-based cells, as ``[...]``."""
    return (cells[..., 0] - 1) * ny + cells[..., 1]


def cell_from_state(s: torch.Tensor, ny: int) -> torch.Tensor:
    """Inverse of ``state_number``: ``[...]`` state numbers to ``[..., 2]`` 1-based cells."""
    return torch.stack([(s - 1) // ny + 1, (s - 1) % ny + 1], dim=-1)


def index_of_cell(cells: torch.Tensor, ny: int) -> torch.Tensor:
    """0-based flat index ``(x - 1) * Ny + (y - 1)`` of ``[..., 2]`` 1-based cells."""
    return state_number(cells, ny) - 1


def cell_from_index(index: torch.Tensor, ny: int) -> torch.Tensor:
    """Inverse of ``index_of_cell``: ``[...]`` flat indices to ``[..., 2]`` 1-based cells."""
    return cell_from_state(index + 1, ny)


def grid_cells(nx: int, ny: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """All cells in flat-index order, ``[Nx * Ny, 2]`` int64, 1-based."""
    return cell_from_index(torch.arange(nx * ny, device=device), ny)


def move_tables(
    nx: int, ny: int, n_actions: int, device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each move leads from each cell, and whether it is allowed.

    A move off the grid is not allowed; if taken anyway it leaves the UAV in place.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_actions: 4 (the paper's moves) or 5 (with hover).
        device: Device of the tables.

    Returns:
        ``(next_index, allowed)``, both ``[Nx * Ny, n_actions]``: the 0-based flat index reached
        (int64) and the action mask (bool).
    """
    cells = grid_cells(nx, ny, device)
    target = cells.unsqueeze(1) + MOVES[:n_actions].to(device)
    allowed = (
        (target[..., 0] >= 1)
        & (target[..., 0] <= nx)
        & (target[..., 1] >= 1)
        & (target[..., 1] <= ny)
    )
    here = torch.arange(nx * ny, device=device).unsqueeze(1).expand(-1, n_actions)
    next_index = torch.where(allowed, index_of_cell(target, ny), here)
    return next_index, allowed
