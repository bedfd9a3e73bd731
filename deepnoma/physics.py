"""The physics of the uplink NOMA grid world: one batched, pure-function source of truth.

Every reward in deepnoma is computed here: the TorchRL env, the Gymnasium and PettingZoo faces,
the oracles and the baselines all call these functions, and nothing else re-derives a gain, an
association, a rate or a penalty. Equation numbers refer to the paper
("Trajectory Planning using Q-learning for Multi-UAV Enabled Up-Link NOMA").

Conventions:
    * Cells are 1-based ``(x, y)`` pairs on an ``Nx x Ny`` grid (eq. 2). A UAV or a user sits above
      the centre of its cell, at ``(x * c, y * c)`` metres for a cell size ``c``; the UAVs fly at
      altitude ``H``.
    * Every function broadcasts over arbitrary leading dimensions ``...`` and contains no Python
      loop over users or UAVs. ``N`` is the number of UAVs, ``C`` the number of candidate user
      cells.
    * Floating outputs are ``float32`` unless ``dtype=torch.float64`` is asked for; tensors stay
      on the device of their inputs.

The cell size is not given by the paper. Its default of 10 m makes the per-cluster optimum of
eq. (14) the cluster centres (5, 5) and (15, 5) named in the paper; see ``ChannelParams``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "ChannelParams",
    "RewardBreakdown",
    "association_keys",
    "central_reward",
    "channel_gains",
    "dbm_to_watt",
    "evaluate",
    "expected_served_gain",
    "fixed_association_keys",
    "gain_lut",
    "gain_of_distance",
    "per_uav_reward",
    "rate_of_gain",
    "rewards",
    "shared_cells",
    "squared_cell_distance",
]


def dbm_to_watt(dbm: float) -> float:
    """Convert a power in dBm to watts: ``10 ** ((dbm - 30) / 10)``."""
    return 10.0 ** ((dbm - 30.0) / 10.0)


class ChannelParams(BaseModel):
    """The channel and penalty part of a scenario: everything eqs. (7)-(11) and (20) need.

    Build it from plain values (every field has the paper's value as its default)::

        ChannelParams()                                  # the paper: 23 dBm, -80 dBm, 100 m
        ChannelParams(tx_power_dbm=20.0, cell_size_m=5.0)

    or from a preset in ``deepnoma/configs/`` (through the config loader)::

        from deepnoma.config.loader import channel_params_from_preset
        channel_params_from_preset("paper_2uav")

    Every value is bounded so that the float32 rewards stay finite on any grid of up to
    ``MAX_USERS`` cells:

    * ``cell_size_m`` and ``altitude_m`` in [1e-3, 1e5] m, ``path_loss_exponent`` in (0, 10]:
      the largest gain ``altitude_m^-alpha`` is at most 1e30, and ``d^-alpha`` at any distance
      is computed in float64 from a squared distance that neither overflows nor reaches 0.
    * ``tx_power_dbm`` in [-100, 100] dBm (0.1 pW to 10 MW) and ``noise_dbm`` in [-200, 100]
      dBm (-200 dBm is below the thermal noise of a 1 Hz band at 1 K): ``P / sigma^2`` lies in
      [1e-20, 1e30], finite and non-zero in float32 (a larger exponent overflowed
      ``dbm_to_watt``, an infinite scale made ``inf * 0 = NaN`` rates).
    * Together (the model validator): the worst case of ``P / sigma^2 * sum_k h_k``, every one
      of ``MAX_USERS`` users directly below a UAV, ``P / sigma^2 * altitude_m^-alpha *
      MAX_USERS``, must stay below half the float32 maximum, so that ``log2(1 + snr * sum h)``
      is finite (at most 128 bit/s/Hz per UAV).
    * Penalties in [-1e6, 0]: a penalty, never a bonus, small enough for discounted returns.

    Attributes:
        cell_size_m: Side of one grid cell in metres. The paper gives none; 10 m is our choice
            (it puts the eq. 14 optimum on the cluster centres, as the paper reports).
        altitude_m: UAV flying altitude H in metres (the paper: 100 m).
        tx_power_dbm: User transmit power P in dBm (the paper: 23 dBm).
        noise_dbm: Noise power sigma^2 in dBm (the paper: -80 dBm).
        path_loss_exponent: alpha in h = 1 / d^alpha (the paper, eq. 8: 2).
        collision_penalty: Centralized reward when any two UAVs share a cell (eq. 7: -50).
        local_collision_penalty: Per-UAV reward of a UAV sharing its cell (eq. 20: -5).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    MAX_USERS: ClassVar[int] = 2**20
    """Most user cells (grid cells) the finiteness bound covers; ``GridConfig`` enforces it."""

    cell_size_m: float = Field(10.0, ge=1e-3, le=1e5)
    altitude_m: float = Field(100.0, ge=1e-3, le=1e5)
    tx_power_dbm: float = Field(23.0, ge=-100.0, le=100.0)
    noise_dbm: float = Field(-80.0, ge=-200.0, le=100.0)
    path_loss_exponent: float = Field(2.0, gt=0, le=10.0)
    collision_penalty: float = Field(-50.0, ge=-1e6, le=0.0)
    local_collision_penalty: float = Field(-5.0, ge=-1e6, le=0.0)

    @model_validator(mode="after")
    def _finite_in_float32(self) -> ChannelParams:
        # In dB, so that the check itself cannot overflow whatever the values.
        peak_db = (
            self.tx_power_dbm
            - self.noise_dbm
            - 10.0 * self.path_loss_exponent * math.log10(self.altitude_m)
        )
        limit_db = 10.0 * math.log10(float(torch.finfo(torch.float32).max) / 2 / self.MAX_USERS)
        if peak_db > limit_db:
            raise ValueError(
                f"P/sigma^2 * altitude_m^-path_loss_exponent = {peak_db:.1f} dB (tx_power_dbm="
                f"{self.tx_power_dbm:g}, noise_dbm={self.noise_dbm:g}, altitude_m="
                f"{self.altitude_m:g}, path_loss_exponent={self.path_loss_exponent:g}) is above "
                f"{limit_db:.1f} dB: the rates of up to {self.MAX_USERS} users near a UAV would "
                "overflow float32; lower tx_power_dbm or path_loss_exponent, or raise noise_dbm "
                "or altitude_m"
            )
        return self

    @property
    def snr_scale(self) -> float:
        """P / sigma^2 as a linear ratio (the paper: 1.995e10)."""
        return dbm_to_watt(self.tx_power_dbm) / dbm_to_watt(self.noise_dbm)


@dataclass(frozen=True)
class RewardBreakdown:
    """The rewards of one slot and what they are made of.

    Attributes:
        central: ``[...]`` centralized reward, eq. (7).
        per_uav: ``[..., N]`` decentralized per-UAV reward, eq. (20).
        rate: ``[..., N]`` rate log2(1 + P/sigma^2 * sum h) of each UAV; 0 for a UAV serving nobody.
        assoc: ``[..., C]`` 0-based index of the UAV serving each user cell, -1 where no user is
            present (for ``rewards`` the user cells are the grid cells in flat order, so
            ``assoc.reshape(..., Nx, Ny)`` is the map).
        shared: ``[..., N]`` True where the UAV shares its cell with another UAV.
    """

    central: torch.Tensor
    per_uav: torch.Tensor
    rate: torch.Tensor
    assoc: torch.Tensor
    shared: torch.Tensor

    @property
    def sum_rate(self) -> torch.Tensor:
        """``[...]`` sum of the UAV rates, whether or not UAVs collide."""
        return self.rate.sum(-1)


def squared_cell_distance(uav_cells: torch.Tensor, user_cells: torch.Tensor) -> torch.Tensor:
    """Horizontal squared distance in cells, ``(x_u - x_k)^2 + (y_u - y_k)^2``.

    Args:
        uav_cells: ``[..., N, 2]`` integer 1-based UAV cells.
        user_cells: ``[..., C, 2]`` integer 1-based user cells (leading dims broadcast).

    Returns:
        ``[..., N, C]`` int64.
    """
    delta = uav_cells.long().unsqueeze(-2) - user_cells.long().unsqueeze(-3)
    return delta.square().sum(-1)


def gain_of_distance(
    d2_cells: torch.Tensor, params: ChannelParams, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Power gain for a horizontal squared cell distance, eqs. (8) and (11).

    ``h = 1 / d^alpha`` with ``d^2 = c^2 * d2_cells + H^2`` the squared 3-D distance between a UAV
    above the centre of its cell and a user at the centre of its own. Computed in float64, then
    cast to ``dtype``.

    Args:
        d2_cells: ``[...]`` integer squared distances in cells.
        params: Channel parameters.
        dtype: Floating dtype of the result.

    Returns:
        ``[...]`` gains in 1/m^alpha.
    """
    d2 = d2_cells.to(torch.float64) * params.cell_size_m**2 + params.altitude_m**2
    return d2.pow(-0.5 * params.path_loss_exponent).to(dtype)


def channel_gains(
    uav_cells: torch.Tensor,
    user_cells: torch.Tensor,
    params: ChannelParams,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Gain between every UAV and every user cell, eqs. (8) and (11): ``[..., N, C]``.

    Args:
        uav_cells: ``[..., N, 2]`` integer 1-based UAV cells.
        user_cells: ``[..., C, 2]`` integer 1-based user cells.
        params: Channel parameters.
        dtype: Floating dtype of the result.
    """
    return gain_of_distance(squared_cell_distance(uav_cells, user_cells), params, dtype)


def gain_lut(
    max_d2: int, params: ChannelParams, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Gains of all squared cell distances ``0..max_d2``, shifted by one: ``[max_d2 + 2]``.

    ``lut[0] = 0`` stands for "no user"; ``lut[d2 + 1] = gain_of_distance(d2)``.
    """
    d2 = torch.arange(max_d2 + 1)
    return torch.cat([torch.zeros(1, dtype=dtype), gain_of_distance(d2, params, dtype)])


def _radix_bits(n_uavs: int) -> int:
    return max(1, (n_uavs - 1).bit_length())


def association_keys(d2_cells: torch.Tensor) -> torch.Tensor:
    """Keys whose minimum over the UAV axis picks the serving UAV of each user, eq. (9).

    The gain falls strictly with distance, so the UAV of highest gain is the nearest one.
    ``key = (d2 + 1) * 2^b + n`` (``2^b >= N``) packs the distance above the UAV index ``n``, so
    the smallest key is the nearest UAV, ties going to the lowest index. Integer keys make the
    choice exact, with no floating-point ties. ``key >> b`` is the ``gain_lut`` index.

    Args:
        d2_cells: ``[..., N, C]`` integer squared cell distances.

    Returns:
        ``[..., N, C]`` int32 keys (int64 if int32 cannot hold them).
    """
    n = d2_cells.shape[-2]
    bits = _radix_bits(n)
    fits = (int(d2_cells.max()) + 2 if d2_cells.numel() else 1) << bits < 2**31
    dtype = torch.int32 if fits else torch.int64
    uav = torch.arange(n, device=d2_cells.device, dtype=dtype).unsqueeze(-1)
    return ((d2_cells.to(dtype) + 1) << bits) | uav


def fixed_association_keys(d2_cells: torch.Tensor, owner: torch.Tensor) -> torch.Tensor:
    """Keys that make each user join a designated UAV, whatever the gains (eqs. 15-16).

    The conventional optimization baseline fixes the user sets ``K_i`` in advance (one UAV per
    cluster); passing these keys to ``evaluate`` computes its rates with the same rules.

    Args:
        d2_cells: ``[..., N, C]`` integer squared cell distances.
        owner: ``[C]`` (or broadcastable ``[..., C]``) int64 index of the designated UAV.

    Returns:
        ``[..., N, C]`` keys; the owner's key is the smallest in every column.
    """
    keys = association_keys(d2_cells)
    n = d2_cells.shape[-2]
    uav = torch.arange(n, device=d2_cells.device).unsqueeze(-1)
    big = torch.iinfo(keys.dtype).max
    return torch.where(uav == owner.unsqueeze(-2), keys, torch.full_like(keys, big))


def evaluate(
    keys: torch.Tensor,
    present: torch.Tensor,
    cell_index: torch.Tensor,
    lut: torch.Tensor,
    params: ChannelParams,
    assoc_dtype: torch.dtype = torch.int64,
) -> RewardBreakdown:
    """All rewards of one slot: association (eq. 9), rates, eqs. (7) and (20).

    This is the one place a reward is made; ``rewards`` and every env call it.

    Args:
        keys: ``[..., N, C]`` association keys from ``association_keys`` (any memory layout).
        present: ``[..., C]`` bool user presence; its leading dims broadcast against the keys'
            (e.g. ``[M, 1, C]`` draws against ``[P, N, C]`` placements gives ``[M, P]``).
        cell_index: ``[..., N]`` integer cell encoding of the UAVs (for collisions).
        lut: Gain table from ``gain_lut`` covering every distance in ``keys``.
        params: Channel parameters.
        assoc_dtype: Integer dtype of ``assoc`` (the env stores int8 to halve its copies).

    Returns:
        The ``RewardBreakdown`` of the slot.
    """
    n_uavs = keys.shape[-2]
    bits = _radix_bits(n_uavs)
    best = keys.amin(dim=-2)
    # Presence may carry more leading dims than the keys (many draws for one placement).
    shape = torch.broadcast_shapes(best.shape, present.shape)
    best = best.expand(shape)
    present = present.bool().expand(shape).contiguous()
    nearest = best & ((1 << bits) - 1)
    # Arithmetic masking (a bool viewed as int8 is 0/1) instead of torch.where or masked_fill:
    # several times faster on CPU at these sizes.
    small = torch.int8 if n_uavs < 128 else torch.int32
    flag = present.view(torch.int8) if small is torch.int8 else present.to(small)
    assoc = ((nearest.to(small) + 1) * flag - 1).to(assoc_dtype)
    lut_index = (best >> bits) * present.to(best.dtype)  # 0, the "no user" entry, if absent
    served = lut.index_select(0, lut_index.reshape(-1)).view(shape)
    total = served.new_zeros((*served.shape[:-1], n_uavs))
    # Absent users carry zero gain, so adding them to their nearest UAV changes nothing.
    total.scatter_add_(-1, nearest.long(), served)
    rate = rate_of_gain(total, params)
    shared = shared_cells(cell_index)
    return RewardBreakdown(
        central=central_reward(rate, shared, params),
        per_uav=per_uav_reward(rate, shared, params),
        rate=rate,
        assoc=assoc,
        shared=shared,
    )


def shared_cells(cell_index: torch.Tensor) -> torch.Tensor:
    """Which UAVs share their cell with at least one other UAV.

    Args:
        cell_index: ``[..., N]`` any integer encoding of the UAV cells (equal iff same cell).

    Returns:
        ``[..., N]`` bool.
    """
    # Compare with the UAV axes in front and the batch innermost: broadcasting over two tiny
    # trailing axes is an order of magnitude slower on CPU.
    lead = cell_index.movedim(-1, 0).contiguous()
    same = lead.unsqueeze(1) == lead.unsqueeze(0)
    return (same.sum(1) > 1).movedim(0, -1)


def central_reward(rate: torch.Tensor, shared: torch.Tensor, params: ChannelParams) -> torch.Tensor:
    """Centralized reward, eq. (7) generalized to N UAVs.

    The sum of the UAV rates when all UAVs are in distinct cells, else ``collision_penalty``.

    Args:
        rate: ``[..., N]`` UAV rates.
        shared: ``[..., N]`` bool from ``shared_cells``.
        params: Channel parameters.

    Returns:
        ``[...]`` reward.
    """
    penalty = torch.full_like(rate[..., 0], params.collision_penalty)
    return torch.where(shared.any(-1), penalty, rate.sum(-1))


def per_uav_reward(rate: torch.Tensor, shared: torch.Tensor, params: ChannelParams) -> torch.Tensor:
    """Decentralized reward, eq. (20): ``rate_i`` unless UAV i shares its cell, else -5.

    Args:
        rate: ``[..., N]`` UAV rates.
        shared: ``[..., N]`` bool from ``shared_cells``.
        params: Channel parameters.

    Returns:
        ``[..., N]`` reward of each UAV.
    """
    return torch.where(shared, torch.full_like(rate, params.local_collision_penalty), rate)


def rewards(
    cells: torch.Tensor,
    users: torch.Tensor,
    params: ChannelParams | None = None,
    dtype: torch.dtype = torch.float32,
) -> RewardBreakdown:
    """Rewards of UAVs at ``cells`` for the users of a full presence map (eqs. 7-9, 20).

    Args:
        cells: ``[..., N, 2]`` int64 1-based UAV cells ``(x, y)``.
        users: ``[..., Nx, Ny]`` bool, True where a user is present in cell ``(x, y)`` at index
            ``[x - 1, y - 1]``.
        params: Channel parameters; the paper's when None.
        dtype: Floating dtype of the outputs.

    Returns:
        ``RewardBreakdown`` with ``central [...]``, ``per_uav [..., N]``, ``rate [..., N]``,
        ``shared [..., N]`` and ``assoc [..., Nx, Ny]``.

    Raises:
        ValueError: If a UAV cell lies outside the ``Nx x Ny`` grid of ``users``.
    """
    params = params or ChannelParams()
    nx, ny = users.shape[-2:]
    cells = cells.long()
    if cells.numel() and (
        (cells < 1).any() or (cells[..., 0] > nx).any() or (cells[..., 1] > ny).any()
    ):
        raise ValueError(f"cells must lie in the 1-based {nx}x{ny} grid of `users`; got {cells}")
    gx, gy = torch.meshgrid(
        torch.arange(1, nx + 1, device=cells.device),
        torch.arange(1, ny + 1, device=cells.device),
        indexing="ij",
    )
    keys = association_keys(squared_cell_distance(cells, torch.stack([gx, gy], -1).view(-1, 2)))
    present = users.reshape(*users.shape[:-2], nx * ny).bool()
    lead = torch.broadcast_shapes(keys.shape[:-2], present.shape[:-1])
    cell_index = (cells[..., 0] - 1) * ny + cells[..., 1] - 1
    lut = gain_lut((nx - 1) ** 2 + (ny - 1) ** 2, params, dtype).to(cells.device)
    out = evaluate(
        keys.expand(*lead, *keys.shape[-2:]),
        present.expand(*lead, nx * ny),
        cell_index.expand(*lead, cells.shape[-2]),
        lut,
        params,
    )
    return RewardBreakdown(
        central=out.central,
        per_uav=out.per_uav,
        rate=out.rate,
        assoc=out.assoc.reshape(*lead, nx, ny),
        shared=out.shared,
    )


def expected_served_gain(
    uav_cells: torch.Tensor,
    user_cells: torch.Tensor,
    presence_prob: torch.Tensor,
    params: ChannelParams,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Expected gain summed over a fixed user set, the objective of eqs. (12)-(14).

    ``sum_k p_k / (c^2 * horizontal_distance_k^2 + H^2)`` for alpha = 2 (any alpha in general).

    Args:
        uav_cells: ``[..., 2]`` 1-based candidate UAV cells.
        user_cells: ``[C, 2]`` 1-based cells of the users the UAV serves (e.g. one cluster).
        presence_prob: ``[C]`` presence probability of each of those users.
        params: Channel parameters.
        dtype: Floating dtype of the result.

    Returns:
        ``[...]`` expected served gain.
    """
    gains = channel_gains(uav_cells.unsqueeze(-2), user_cells, params, dtype)[..., 0, :]
    return (gains * presence_prob.to(dtype)).sum(-1)


def rate_of_gain(total_gain: torch.Tensor | float, params: ChannelParams) -> torch.Tensor | float:
    """``log2(1 + P/sigma^2 * g)`` for a total served gain ``g`` (tensor or float)."""
    if isinstance(total_gain, torch.Tensor):
        return torch.log2(1.0 + params.snr_scale * total_gain)
    return math.log2(1.0 + params.snr_scale * total_gain)
