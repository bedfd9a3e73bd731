"""State features ``x(s)`` of joint states for function approximation (Sutton & Barto 9.5).

Every map takes joint states as per-UAV 0-based flat cells ``[..., N]`` (``(x - 1) * Ny + (y -
1)``, the ``("agents", "info", "cell_index")`` the env emits) and returns dense float64
features ``[..., F]``; the binary ones also give the indices of their active features
``[..., n_active]``:

* ``StateAggregation`` (9.5's state aggregation): the joint state's group when each UAV's cell
  is grouped into blocks of ``width x height`` cells, one-hot; blocks of one cell are the table
  lookup itself.
* ``TileCoding`` (9.5.4): ``deepnoma.agents.linear_sarsa.StateFeatures``, the tile coding the
  linear Sarsa learner uses (imported, not copied), with its optional pair blocks and bias.
* ``PolynomialBasis`` (9.5.1, eq. 9.17), ``FourierBasis`` (9.5.2, eq. 9.18) and ``RadialBasis``
  (9.5.5, eq. 9.19) on the normalized coordinates ``s in [0, 1]^{2N}`` (``normalized_coordinates``:
  cell (1, 1) at 0, (Nx, Ny) at 1, as the env's observations).
* ``ValueNetwork`` (9.7): a small multilayer perceptron ``v_hat(s, w)`` on the normalized
  coordinates; its "features" for the semi-gradient rules are the gradient of ``v_hat`` with
  respect to its parameters (``value_and_gradient``).

The dense maps are tabulated over every joint state when the table is small (at most
``TABLE_MAX`` entries): a feature vector is then gathered, so a state's features are the same
bits wherever it sits in a batch (a transcendental function's vectorized and scalar code may
round differently).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn

from deepnoma.actions import from_digits, to_digits

__all__ = [
    "TABLE_MAX",
    "BinaryFeatures",
    "DenseFeatures",
    "FourierBasis",
    "PolynomialBasis",
    "RadialBasis",
    "StateAggregation",
    "StateFeatures",
    "TileCoding",
    "ValueNetwork",
    "feature_matrix",
    "joint_cells",
    "normalized_coordinates",
]

_FEATURE_TABLE_MAX = 2**22  # active-feature indices tabulated by joint state (32 MiB at most)
TABLE_MAX = 2**23
"""Most entries (joint states x features) of a tabulated dense feature map (64 MiB float64)."""

_MAX_FEATURES = 2**16


def joint_cells(n_cells: int, n_uavs: int) -> torch.Tensor:
    """The cells of every joint state, row ``s`` for joint state ``s``: ``[G^N, N]`` int64.

    The numbering of ``NomaSimulator.joint_index`` and ``oracle_vi``: ``s = sum_i c_i
    G^(N-1-i)``.
    """
    radix = torch.tensor([n_cells ** (n_uavs - 1 - i) for i in range(n_uavs)])
    return (torch.arange(n_cells**n_uavs).unsqueeze(-1) // radix) % n_cells


def _joint_index(cells: torch.Tensor, n_cells: int) -> torch.Tensor:
    n = cells.shape[-1]
    radix = torch.tensor([n_cells ** (n - 1 - i) for i in range(n)], device=cells.device)
    return (cells.long() * radix).sum(-1)


def normalized_coordinates(cells: torch.Tensor, nx: int, ny: int) -> torch.Tensor:
    """``[..., N]`` flat cells to ``[..., 2N]`` float64 ``(x_1, y_1, ..., x_N, y_N)`` in [0, 1].

    Cell (1, 1) maps to 0 and (Nx, Ny) to 1 (a one-cell axis to 0), as
    ``NomaSimulator.normalized_positions``.
    """
    c = cells.long()
    x = torch.div(c, ny, rounding_mode="floor").to(torch.float64) / max(nx - 1, 1)
    y = (c % ny).to(torch.float64) / max(ny - 1, 1)
    return torch.stack([x, y], dim=-1).flatten(-2)


def _check_cells(cells: torch.Tensor, n_uavs: int) -> torch.Tensor:
    c = torch.as_tensor(cells)
    if c.dtype.is_floating_point or c.dim() < 1 or c.shape[-1] != n_uavs:
        raise ValueError(f"cells must be [..., {n_uavs}] integer flat cells, got {list(c.shape)}")
    return c.long()


class StateFeatures:
    """Sparse binary features ``x(s)`` of a joint state, given by the indices of the active ones.

    Layout of the ``F`` features (every block is one-hot, so exactly ``n_active`` are 1):

    * **Cells**, ``N * K_cell`` active out of ``N * per_uav``: for UAV ``i`` at 0-based flat cell
      ``c``, ``i * per_uav + cell_table[c, k]`` for ``k < K_cell``.

      - ``onehot``: ``per_uav = G`` and ``cell_table[c] = [c]`` (``K_cell = 1``): a table of each
        UAV's cell.
      - ``tiles``: ``n_tilings`` grid tilings of square tiles ``tile_width`` cells wide, tiling
        ``t`` shifted by ``(t, 3t) mod tile_width`` cells (Sutton & Barto 9.5.4's asymmetric
        ``(1, 3)`` displacement; on a grid of whole cells only whole-cell shifts differ). A tile
        is active when it holds the UAV's cell: nearby cells share tiles (generalization),
        and with ``n_tilings = tile_width`` every cell still has its own set of tiles.

    * **Pairs**, 1 active per pair ``i < j`` (pairs in lexicographic order) when
      ``relative_clip = K > 0``: the one-hot of the clipped offset
      ``dx = clip(x_j - x_i, -K, K)``, ``dy = clip(y_j - y_i, -K, K)``, at
      ``pair_base + p * (2K + 1)^2 + (dx + K) * (2K + 1) + (dy + K)``. With ``K >= 2`` every
      configuration from which one joint move can put two UAVs in one cell (``|dx| + |dy| <= 2``)
      has its own feature, so with per-joint-action weights the immediate collision penalty is
      a function of this feature alone: that is how the centralized learner sees collisions.
    * **Pair regions**, 1 active per pair when ``pair_regions = R > 0``: the grid is cut into
      ``R x R``-cell regions (``ceil(Nx / R) * ceil(Ny / R) = Q`` of them, region
      ``(x // R) * ceil(Ny / R) + y // R`` of 0-based ``(x, y)``) and the feature is the one-hot
      of the pair's regions, at ``region_base + p * Q^2 + region_i * Q + region_j``. A coarse
      conjunction (Sutton & Barto 9.5): additive per-UAV cell terms cannot make one UAV's best
      move depend on where another UAV is (which cluster is already served); this block can,
      at a coarse scale.
    * **Bias**, always active, the last feature ``F - 1``.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        features: ``"onehot"`` or ``"tiles"``.
        relative_clip: K (0: no pair features).
        tile_width: Tile side in cells (``tiles`` only).
        n_tilings: Number of tilings (``tiles`` only).
        pair_regions: Region side R of the pair-region block (0: no such block).
        device: Device of the index tables.
    """

    def __init__(
        self,
        nx: int,
        ny: int,
        n_uavs: int,
        features: str = "onehot",
        relative_clip: int = 2,
        tile_width: int = 4,
        n_tilings: int = 4,
        pair_regions: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        self.nx, self.ny, self.n_uavs = nx, ny, n_uavs
        cells = torch.arange(nx * ny, device=device)
        self.xy = torch.stack([cells // ny, cells % ny], dim=-1)  # [G, 2] 0-based (x-1, y-1)
        if features == "onehot":
            self.cell_table = cells.unsqueeze(-1)  # [G, 1]
            self.per_uav = nx * ny
        elif features == "tiles":
            w = tile_width
            t = torch.arange(n_tilings, device=device)
            shift = torch.stack([t % w, (3 * t) % w], dim=-1)  # [T, 2] whole cells
            tiles_x, tiles_y = nx // w + 2, ny // w + 2  # covers every shift
            tile = (self.xy.unsqueeze(1) + shift) // w  # [G, T, 2]
            per_tiling = tiles_x * tiles_y
            self.cell_table = t * per_tiling + tile[..., 0] * tiles_y + tile[..., 1]  # [G, T]
            self.per_uav = n_tilings * per_tiling
        else:
            raise ValueError(f"features must be 'onehot' or 'tiles', got {features!r}")
        self.k = relative_clip
        pairs = torch.combinations(torch.arange(n_uavs, device=device), r=2)
        if relative_clip == 0 or n_uavs < 2:
            pairs = pairs[:0]
        self.pair_i, self.pair_j = pairs[:, 0], pairs[:, 1]  # [P]
        self.pair_size = (2 * relative_clip + 1) ** 2
        self.pair_base = n_uavs * self.per_uav
        self.region_base = self.pair_base + pairs.shape[0] * self.pair_size
        all_pairs = torch.combinations(torch.arange(n_uavs, device=device), r=2)
        if pair_regions == 0:
            all_pairs = all_pairs[:0]
        self.region_i, self.region_j = all_pairs[:, 0], all_pairs[:, 1]  # [P']
        r = max(pair_regions, 1)
        ry = -(-ny // r)
        self.n_regions = -(-nx // r) * ry
        self.region = (self.xy[:, 0] // r) * ry + self.xy[:, 1] // r  # [G]
        self.bias = self.region_base + all_pairs.shape[0] * self.n_regions**2
        self.n_features = self.bias + 1
        self.n_active = n_uavs * self.cell_table.shape[1] + pairs.shape[0] + all_pairs.shape[0] + 1
        self._region_offset = self.region_base + torch.arange(all_pairs.shape[0], device=device) * (
            self.n_regions**2
        )
        self._uav_offset = (torch.arange(n_uavs, device=device) * self.per_uav).view(-1, 1)
        self._pair_offset = self.pair_base + torch.arange(pairs.shape[0], device=device) * (
            self.pair_size
        )
        # The active features of every joint state, when few enough: one gather per call.
        g = nx * ny
        self._table: torch.Tensor | None = None
        if g**n_uavs * self.n_active <= _FEATURE_TABLE_MAX:
            every = torch.arange(g**n_uavs, device=device)
            self._table = self._active(to_digits(every, n_uavs, g))

    def active(self, cells: torch.Tensor) -> torch.Tensor:
        """Indices of the active features of joint states.

        Args:
            cells: ``[..., N]`` int64 0-based flat cells, ``(x - 1) * Ny + (y - 1)``.

        Returns:
            ``[..., n_active]`` int64 distinct feature indices in ``0..F-1``: cells (UAV by
            UAV), pair offsets, pair regions, bias.
        """
        if self._table is None:
            return self._active(cells)
        joint = from_digits(cells, self.nx * self.ny)
        return self._table.index_select(0, joint.reshape(-1)).view(*joint.shape, self.n_active)

    def _active(self, cells: torch.Tensor) -> torch.Tensor:
        """``active`` computed from the cells (what the table holds, and the large-grid path)."""
        lead = cells.shape[:-1]
        per_cell = self.cell_table[cells] + self._uav_offset  # [..., N, K_cell]
        per_cell = per_cell.reshape(*lead, per_cell.shape[-2] * per_cell.shape[-1])
        parts = [per_cell]
        if self.pair_i.numel():
            xy = self.xy[cells]  # [..., N, 2]
            d = (xy[..., self.pair_j, :] - xy[..., self.pair_i, :]).clamp(-self.k, self.k)
            d = d + self.k
            parts.append(self._pair_offset + d[..., 0] * (2 * self.k + 1) + d[..., 1])
        if self.region_i.numel():
            reg = self.region[cells]  # [..., N]
            parts.append(
                self._region_offset
                + reg[..., self.region_i] * self.n_regions
                + reg[..., self.region_j]
            )
        parts.append(torch.full((*lead, 1), self.bias, dtype=torch.long, device=cells.device))
        return torch.cat(parts, dim=-1)


class BinaryFeatures:
    """Binary features given by the indices of their active ones (a fixed number per state).

    Args:
        active_fn: Maps ``[..., N]`` cells to ``[..., n_active]`` distinct feature indices.
        n_features: F.
        n_active: Active features per state.
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
    """

    def __init__(
        self,
        active_fn: object,
        n_features: int,
        n_active: int,
        nx: int,
        ny: int,
        n_uavs: int,
    ) -> None:
        self._active_fn = active_fn
        self.n_features, self.n_active = n_features, n_active
        self.nx, self.ny, self.n_uavs = nx, ny, n_uavs

    def active(self, cells: torch.Tensor) -> torch.Tensor:
        """``[..., n_active]`` int64 indices of the active features of ``[..., N]`` cells."""
        c = _check_cells(cells, self.n_uavs)
        return self._active_fn(c)  # type: ignore[operator]

    def features(self, cells: torch.Tensor) -> torch.Tensor:
        """Dense ``[..., F]`` float64 0/1 features of ``[..., N]`` cells."""
        idx = self.active(cells)
        out = torch.zeros(*idx.shape[:-1], self.n_features, dtype=torch.float64, device=idx.device)
        return out.scatter_(-1, idx, 1.0)


class StateAggregation(BinaryFeatures):
    """State aggregation (9.5): one feature per group of joint states, exactly one active.

    Each UAV's cell falls in a block of ``width x height`` cells (``Q = ceil(Nx / width) *
    ceil(Ny / height)`` blocks, block ``(x // width) * ceil(Ny / height) + y // height`` of
    0-based ``(x, y)``); the joint state's group is the tuple of its UAVs' blocks, ``F = Q^N``.
    With ``width = height = 1`` every joint state is its own group: the table lookup.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        width: Block width in cells (along x).
        height: Block height in cells (along y).
    """

    def __init__(self, nx: int, ny: int, n_uavs: int, width: int, height: int) -> None:
        if width < 1 or height < 1:
            raise ValueError(f"block width and height must be >= 1, got {width} x {height}")
        qy = -(-ny // height)
        self.n_blocks = -(-nx // width) * qy
        cells = torch.arange(nx * ny)
        self.block_of_cell = (cells // ny // width) * qy + (cells % ny) // height  # [G]
        n_groups = self.n_blocks**n_uavs
        if n_groups > _MAX_FEATURES:
            raise ValueError(
                f"{self.n_blocks}^{n_uavs} = {n_groups} groups are more than {_MAX_FEATURES} "
                "features: use larger blocks"
            )
        super().__init__(self._group, n_groups, 1, nx, ny, n_uavs)

    def _group(self, cells: torch.Tensor) -> torch.Tensor:
        blocks = self.block_of_cell.to(cells.device)[cells]
        return _joint_index(blocks, self.n_blocks).unsqueeze(-1)


class TileCoding(BinaryFeatures):
    """Tile coding (9.5.4): ``StateFeatures`` of ``deepnoma.agents.linear_sarsa``.

    Each UAV's cell is coded by ``n_tilings`` offset tilings of ``tile_width``-cell square
    tiles (the asymmetric ``(1, 3)`` offsets); optional pair blocks (clipped offsets, coarse
    pair regions) and the always-active bias feature come with it. See ``StateFeatures`` for
    the layout.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        tile_width: Tile side in cells.
        n_tilings: Number of tilings.
        relative_clip: Pair-offset clip K (0: no pair-offset block).
        pair_regions: Region side of the pair-region block (0: none).
        features: ``"tiles"``, or ``"onehot"`` for each UAV's cell one-hot (per UAV, not
            joint: for the joint table use ``StateAggregation(width=1, height=1)``).
    """

    def __init__(
        self,
        nx: int,
        ny: int,
        n_uavs: int,
        tile_width: int = 4,
        n_tilings: int = 4,
        relative_clip: int = 0,
        pair_regions: int = 0,
        features: str = "tiles",
    ) -> None:
        self.state_features = StateFeatures(
            nx, ny, n_uavs, features, relative_clip, tile_width, n_tilings, pair_regions
        )
        sf = self.state_features
        super().__init__(sf.active, sf.n_features, sf.n_active, nx, ny, n_uavs)


class DenseFeatures:
    """A dense feature map of the normalized coordinates, tabulated when small.

    Subclasses define ``_compute(coords [..., 2N]) -> [..., F]``.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        n_features: F.
    """

    def __init__(self, nx: int, ny: int, n_uavs: int, n_features: int) -> None:
        if n_features > _MAX_FEATURES:
            raise ValueError(
                f"{n_features} features are more than {_MAX_FEATURES}: lower the order (or use "
                "max_degree)"
            )
        self.nx, self.ny, self.n_uavs, self.n_features = nx, ny, n_uavs, n_features
        self.dims = 2 * n_uavs
        n_states = (nx * ny) ** n_uavs
        self._table: torch.Tensor | None = None
        if n_states * n_features <= TABLE_MAX:
            coords = normalized_coordinates(joint_cells(nx * ny, n_uavs), nx, ny)
            self._table = self._compute(coords)

    def _compute(self, coords: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def max_square_norm(self) -> float:
        """``max_s ||x(s)||^2`` over every joint state, from the map's structure.

        For maps too large to enumerate; subclasses give the exact maximum (up to rounding)
        or, where they say so, a bound.
        """
        raise NotImplementedError

    def features(self, cells: torch.Tensor) -> torch.Tensor:
        """``[..., F]`` float64 features of ``[..., N]`` cells."""
        c = _check_cells(cells, self.n_uavs)
        if self._table is not None:
            joint = _joint_index(c, self.nx * self.ny).cpu()
            out = self._table.index_select(0, joint.reshape(-1))
            return out.view(*joint.shape, self.n_features).to(c.device)
        return self._compute(normalized_coordinates(c, self.nx, self.ny))


def _exponents(dims: int, order: int, max_degree: int | None) -> torch.Tensor:
    """``[F, d]`` int64: every ``c in {0..order}^d`` (with ``sum c <= max_degree`` if given)."""
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    if (order + 1) ** dims > 4 * _MAX_FEATURES and max_degree is None:
        raise ValueError(
            f"(order + 1)^d = {order + 1}^{dims} features: too many; lower the order or give "
            "max_degree"
        )
    rows = [
        c
        for c in itertools.product(range(order + 1), repeat=dims)
        if max_degree is None or sum(c) <= max_degree
    ]
    return torch.tensor(rows, dtype=torch.long)


class PolynomialBasis(DenseFeatures):
    """Polynomial features ``x_i(s) = prod_j s_j^{c_ij}`` (eq. 9.17), ``c_i in {0..n}^{2N}``.

    ``(n + 1)^{2N}`` features (the constant included), or those of total degree at most
    ``max_degree``.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        order: n, the largest exponent per coordinate.
        max_degree: Keep only ``sum_j c_ij <= max_degree`` (None: all).
    """

    def __init__(
        self, nx: int, ny: int, n_uavs: int, order: int, max_degree: int | None = None
    ) -> None:
        self.exponents = _exponents(2 * n_uavs, order, max_degree)  # [F, d]
        super().__init__(nx, ny, n_uavs, self.exponents.shape[0])

    def _compute(self, coords: torch.Tensor) -> torch.Tensor:
        e = self.exponents.to(coords.device, torch.float64)
        return coords.unsqueeze(-2).pow(e).prod(-1)

    def max_square_norm(self) -> float:
        """``F``: each feature is at most 1, and every one is 1 at cell ``(Nx, Ny)``.

        On ``[0, 1]^{2N}`` a product of powers is at most 1; where every coordinate is 1
        (every UAV in cell ``(Nx, Ny)``) each is 1.
        """
        return float(self.n_features)


class FourierBasis(DenseFeatures):
    """Fourier cosine features ``x_i(s) = cos(pi s^T c_i)`` (eq. 9.18), ``c_i in {0..n}^{2N}``.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        order: n.
        max_degree: Keep only ``sum_j c_ij <= max_degree`` (None: all).
    """

    def __init__(
        self, nx: int, ny: int, n_uavs: int, order: int, max_degree: int | None = None
    ) -> None:
        self.frequencies = _exponents(2 * n_uavs, order, max_degree)  # [F, d]
        super().__init__(nx, ny, n_uavs, self.frequencies.shape[0])

    def _compute(self, coords: torch.Tensor) -> torch.Tensor:
        c = self.frequencies.to(coords.device, torch.float64)
        return torch.cos(math.pi * (coords @ c.T))

    def max_square_norm(self) -> float:
        """``F``: every feature is a cosine, and 1 where all coordinates are 0 (cell (1, 1))."""
        return float(self.n_features)


class RadialBasis(DenseFeatures):
    """Gaussian radial basis functions ``x_i(s) = exp(-||s - c_i||^2 / (2 sigma^2))`` (9.19).

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        per_axis: Centers per normalized coordinate, evenly spaced on [0, 1]: ``per_axis^{2N}``
            centers on a regular grid (ignored when ``centers`` is given).
        sigma: Width (None: the grid spacing ``1 / (per_axis - 1)``).
        centers: ``[C, 2N]`` explicit centers in normalized coordinates.
    """

    def __init__(
        self,
        nx: int,
        ny: int,
        n_uavs: int,
        per_axis: int = 3,
        sigma: float | None = None,
        centers: torch.Tensor | None = None,
    ) -> None:
        d = 2 * n_uavs
        # The centers of one axis when they form a regular grid (``max_square_norm``).
        axis: torch.Tensor | None = None
        if centers is None:
            if per_axis < 1:
                raise ValueError(f"per_axis must be >= 1, got {per_axis}")
            if per_axis**d > _MAX_FEATURES:
                raise ValueError(f"{per_axis}^{d} centers are too many: lower per_axis")
            axis = torch.linspace(0.0, 1.0, per_axis, dtype=torch.float64)
            centers = torch.cartesian_prod(*([axis] * d)).reshape(-1, d)
            spacing = 1.0 / (per_axis - 1) if per_axis > 1 else 1.0
        else:
            centers = torch.as_tensor(centers, dtype=torch.float64)
            if centers.dim() != 2 or centers.shape[1] != d:
                raise ValueError(f"centers must be [C, {d}], got {list(centers.shape)}")
            spacing = 1.0
        self.centers = centers
        self.axis = axis
        self.sigma = spacing if sigma is None else float(sigma)
        if not self.sigma > 0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        super().__init__(nx, ny, n_uavs, centers.shape[0])

    def _compute(self, coords: torch.Tensor) -> torch.Tensor:
        diff = coords.unsqueeze(-2) - self.centers.to(coords.device)
        return torch.exp(-diff.square().sum(-1) / (2.0 * self.sigma**2))

    def max_square_norm(self) -> float:
        """The exact maximum for centers on a regular grid; ``F`` (a bound) for explicit ones.

        On the grid ``||x(s)||^2 = sum_i exp(-||s - c_i||^2 / sigma^2)`` factors over the
        coordinates, ``prod_j sum_k exp(-(s_j - a_k)^2 / sigma^2)`` (``a`` the centers of one
        axis), and the joint states take every combination of coordinates, so the maximum is
        the product over the ``2N`` coordinates of each factor's maximum over the values the
        coordinate takes (``x / (Nx - 1)`` or ``y / (Ny - 1)``).
        """
        if self.axis is None:
            return float(self.n_features)
        best = 1.0
        for j in range(self.dims):
            size = self.nx if j % 2 == 0 else self.ny
            values = torch.arange(size, dtype=torch.float64) / max(size - 1, 1)
            diff = values.unsqueeze(-1) - self.axis
            best *= float(torch.exp(-diff.square() / self.sigma**2).sum(-1).max())
        return best


def feature_matrix(fmap: BinaryFeatures | DenseFeatures) -> torch.Tensor:
    """The features of every joint state, ``X [G^N, F]`` float64 (for the exact objectives)."""
    return fmap.features(joint_cells(fmap.nx * fmap.ny, fmap.n_uavs))


class ValueNetwork(nn.Module):
    """A small multilayer perceptron ``v_hat(s, w)`` of the normalized coordinates (9.7).

    ``2N -> hidden... -> 1`` with ``tanh`` hidden units, float64. The module's own parameters
    are one member's; the stacked forms (``value``, ``value_and_gradient``) take the
    parameters of ``K`` members as flat vectors ``w [K, P]`` (the order of ``parameters()``,
    each flattened), the form the semi-gradient rules of ``deepnoma.approx.rules`` update with
    ``x = grad v_hat``. Each member is computed on its own (the same operations as a one-member
    call), so stacking changes no bits.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        hidden: Hidden layer widths.
    """

    def __init__(self, nx: int, ny: int, n_uavs: int, hidden: Sequence[int] = (32,)) -> None:
        super().__init__()
        self.nx, self.ny, self.n_uavs = nx, ny, n_uavs
        widths = [2 * n_uavs, *hidden, 1]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(itertools.pairwise(widths)):
            layers.append(nn.Linear(a, b, dtype=torch.float64))
            if i < len(widths) - 2:
                layers.append(nn.Tanh())
        self.net = nn.Sequential(*layers)
        self._shapes = [(name, p.shape) for name, p in self.named_parameters()]
        self.n_parameters = sum(p.numel() for p in self.parameters())

    def forward(self, cells: torch.Tensor) -> torch.Tensor:
        """``v_hat`` ``[...]`` of ``[..., N]`` cells with the module's own parameters."""
        coords = normalized_coordinates(_check_cells(cells, self.n_uavs), self.nx, self.ny)
        return self.net(coords).squeeze(-1)

    def initial_parameters(self, seeds: Sequence[int]) -> torch.Tensor:
        """``[K, P]`` float64 initial parameters, member ``k`` from its own generator.

        Every layer's weight and bias uniform in ``+-1 / sqrt(fan_in)`` (``nn.Linear``'s
        range), drawn from ``torch.Generator().manual_seed(seeds[k])``.
        """
        out = []
        for seed in seeds:
            g = torch.Generator().manual_seed(int(seed))
            parts = []
            for layer in self.net:
                if isinstance(layer, nn.Linear):
                    bound = 1.0 / math.sqrt(layer.in_features)
                    for p in (layer.weight, layer.bias):
                        u = torch.rand(p.numel(), generator=g, dtype=torch.float64)
                        parts.append((2.0 * u - 1.0) * bound)
            out.append(torch.cat(parts))
        return torch.stack(out)

    def _unflatten(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        params, i = {}, 0
        for name, shape in self._shapes:
            n = math.prod(shape)
            params[name] = flat[i : i + n].view(shape)
            i += n
        return params

    def value(self, w: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
        """``v_hat`` of ``K`` members: ``w [K, P]``, cells ``[K, ...,  N]`` to ``[K, ...]``."""
        return torch.stack(
            [
                torch.func.functional_call(self, self._unflatten(wk.clone()), (ck,))
                for wk, ck in zip(w, cells, strict=True)
            ]
        )

    def value_and_gradient(
        self, w: torch.Tensor, cells: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``v_hat`` and its gradient in the parameters, per state, for ``K`` members.

        Args:
            w: ``[K, P]`` flat parameters.
            cells: ``[K, M, N]`` cells.

        Returns:
            ``(value [K, M], gradient [K, M, P])``: the gradient is the "feature vector" the
            semi-gradient rules take for ``x`` (with ``value`` passed as ``value``).
        """

        def one(flat: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
            return torch.func.functional_call(self, self._unflatten(flat), (cell,))

        grad_one = torch.func.vmap(torch.func.grad_and_value(one), in_dims=(None, 0))
        values, grads = [], []
        for wk, ck in zip(w, cells, strict=True):
            g, v = grad_one(wk.clone(), ck)
            values.append(v)
            grads.append(g)
        return torch.stack(values), torch.stack(grads)
