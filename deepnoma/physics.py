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

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "FADING_PEAK",
    "LOS_ENVIRONMENTS",
    "ChannelParams",
    "RewardBreakdown",
    "association",
    "association_keys",
    "central_reward",
    "central_served",
    "channel_gains",
    "dbm_to_watt",
    "elevation_deg",
    "evaluate",
    "evaluate_gains",
    "evaluate_served",
    "expected_served_gain",
    "fading_power",
    "fixed_association_keys",
    "gain_falls_with_distance",
    "gain_lut",
    "gain_of_distance",
    "los_mean_gain",
    "los_probability",
    "per_uav_reward",
    "rate_of_gain",
    "rewards",
    "serving_uav",
    "shared_cells",
    "squared_cell_distance",
    "uniform_of_words",
]


def dbm_to_watt(dbm: float) -> float:
    """Convert a power in dBm to watts: ``10 ** ((dbm - 30) / 10)``."""
    return 10.0 ** ((dbm - 30.0) / 10.0)


class ChannelParams(BaseModel):
    """The channel and penalty part of a scenario: everything eqs. (7)-(11) and (20) need.

    Build it from plain values (every field has the paper's value as its default)::

        ChannelParams()                                  # the paper: 23 dBm, -80 dBm, 100 m
        ChannelParams(tx_power_dbm=20.0, cell_size_m=5.0)

    or from a preset in ``configs/`` (through the config loader)::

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
        model: The mean-gain model; this class is the paper's ``"free_space"``. Other models
            subclass it (``deepnoma.scenario.channels``) and override ``mean_gain``.
        fading: Small-scale fading on top of the mean gain, drawn per slot and (UAV, user):
            ``"none"`` (the paper), ``"rayleigh"`` (``|h|^2 ~ Exp(1)``) or ``"rician"`` (K
            factor ``rician_k``); ``E|h|^2 = 1`` in each, so the mean gain is kept.
        rician_k: Rician K factor (LoS to scattered power, linear), given with
            ``fading="rician"`` only (and then required).
        association: ``"highest_gain"`` (eq. 9 on the gains of the slot, fading included) or
            ``"highest_mean_gain"`` (on the mean gains: the nearest UAV). The same without
            fading.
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
    model: Literal["free_space"] = "free_space"
    fading: Literal["none", "rayleigh", "rician"] = "none"
    rician_k: float | None = Field(None, ge=0.0, le=1e4)
    association: Literal["highest_gain", "highest_mean_gain"] = "highest_gain"

    @model_validator(mode="after")
    def _finite_in_float32(self) -> ChannelParams:
        if self.rician_k is not None and self.fading != "rician":
            raise ValueError(
                f"rician_k={self.rician_k:g} is the K factor of Rician fading, but "
                f"fading={self.fading!r}: set fading=rician, or drop rician_k"
            )
        if self.rician_k is None and self.fading == "rician":
            raise ValueError(
                "fading=rician needs its K factor: give rician_k >= 0 (linear power ratio of "
                "the line-of-sight to the scattered path; 0 is Rayleigh), e.g. rician_k=3"
            )
        # In dB, so that the check itself cannot overflow whatever the values. Fading can
        # multiply a gain by up to FADING_PEAK (the largest power its uniforms can give).
        peak_db = (
            self.tx_power_dbm
            - self.noise_dbm
            - 10.0 * self.path_loss_exponent * math.log10(self.altitude_m)
            + (0.0 if self.fading == "none" else 10.0 * math.log10(FADING_PEAK))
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

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Mean power gain at integer squared horizontal cell distances ``[...]`` -> ``[...]``.

        The free-space gain of eqs. (8) and (11), ``gain_of_distance``; channel models override
        it. It must depend on the distance only (the simulator tabulates it per distance).
        """
        return gain_of_distance(d2_cells, self, dtype)


FADING_PEAK = 100.0
"""Bound on a fading power ``|h|^2`` drawn by ``fading_power`` from 53-bit uniforms.

The uniforms are at least ``2^-54``, so ``-ln u`` stays below 38: Rayleigh powers are below
38, Rician ones below ``(sqrt(K/(K+1)) + sqrt(38/(K+1)))^2``, which is 38 at most (K = 0).
``ChannelParams`` keeps float32 rates finite under this bound.
"""

LOS_ENVIRONMENTS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
    "highrise_urban": (27.23, 0.08, 2.3, 34.0),
}
"""``(a, b, eta_los_db, eta_nlos_db)`` of the air-to-ground model of Al-Hourani, Kandeepan and
Lardner, "Optimal LAP altitude for maximum coverage", IEEE Wireless Commun. Lett., 2014."""


def elevation_deg(d2_cells: torch.Tensor, cell_size_m: float, altitude_m: float) -> torch.Tensor:
    """Elevation angle in degrees of a UAV seen from a user at a squared cell distance.

    ``theta = atan(H / (c * sqrt(d2)))``: 90 degrees directly below the UAV. float64 ``[...]``.
    """
    horizontal = d2_cells.to(torch.float64).sqrt() * cell_size_m
    return torch.rad2deg(torch.atan2(torch.full_like(horizontal, altitude_m), horizontal))


def los_probability(theta_deg: torch.Tensor, a: float, b: float) -> torch.Tensor:
    """Probability of line of sight, ``1 / (1 + a * exp(-b * (theta - a)))`` (Al-Hourani 2014).

    Args:
        theta_deg: ``[...]`` elevation angles in degrees.
        a: Environment parameter a (``LOS_ENVIRONMENTS``).
        b: Environment parameter b.

    Returns:
        ``[...]`` probabilities, in the dtype of ``theta_deg``.
    """
    return 1.0 / (1.0 + a * torch.exp(-b * (theta_deg - a)))


def los_mean_gain(
    d2_cells: torch.Tensor,
    params: ChannelParams,
    a: float,
    b: float,
    eta_los_db: float,
    eta_nlos_db: float,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Mean gain of the probabilistic line-of-sight air-to-ground channel (Al-Hourani 2014).

    ``d^-alpha * (P_LoS * 10^(-eta_LoS/10) + (1 - P_LoS) * 10^(-eta_NLoS/10))``: the free-space
    gain of the 3-D distance times the expected excess loss, expected over LoS and NLoS, with
    ``P_LoS`` of the elevation angle (``los_probability``). Computed in float64.

    Args:
        d2_cells: ``[...]`` integer squared horizontal cell distances.
        params: Cell size, altitude and path-loss exponent.
        a: Environment parameter a.
        b: Environment parameter b.
        eta_los_db: Mean excess loss with line of sight, dB.
        eta_nlos_db: Mean excess loss without, dB.
        dtype: Floating dtype of the result.

    Returns:
        ``[...]`` mean gains.
    """
    p_los = los_probability(elevation_deg(d2_cells, params.cell_size_m, params.altitude_m), a, b)
    excess = p_los * 10.0 ** (-eta_los_db / 10.0) + (1.0 - p_los) * 10.0 ** (-eta_nlos_db / 10.0)
    return (gain_of_distance(d2_cells, params, torch.float64) * excess).to(dtype)


def gain_falls_with_distance(params: ChannelParams, max_d2: int) -> bool:
    """Whether the mean gain falls strictly over squared cell distances ``0..max_d2``.

    Then the UAV of highest mean gain is the nearest one, and the integer association keys
    (``association_keys``) with the ``gain_lut`` table compute eq. (9) exactly.
    """
    g = params.mean_gain(torch.arange(max_d2 + 1), torch.float64)
    return bool((g[1:] < g[:-1]).all())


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
        sum_rate: ``[...]`` sum of the UAV rates, whether or not UAVs collide.
        collision: ``[...]`` True where some UAVs share a cell (``shared.any(-1)``).
    """

    central: torch.Tensor
    per_uav: torch.Tensor
    rate: torch.Tensor
    assoc: torch.Tensor
    shared: torch.Tensor
    sum_rate: torch.Tensor
    collision: torch.Tensor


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
    """Mean gain between every UAV and every user cell, eqs. (8) and (11): ``[..., N, C]``.

    ``params.mean_gain`` of the squared cell distances (free space for the paper).

    Args:
        uav_cells: ``[..., N, 2]`` integer 1-based UAV cells.
        user_cells: ``[..., C, 2]`` integer 1-based user cells.
        params: Channel parameters.
        dtype: Floating dtype of the result.
    """
    return params.mean_gain(squared_cell_distance(uav_cells, user_cells), dtype)


def gain_lut(
    max_d2: int, params: ChannelParams, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Gains of all squared cell distances ``0..max_d2``, shifted by one: ``[max_d2 + 2]``.

    ``lut[0] = 0`` stands for "no user"; ``lut[d2 + 1] = params.mean_gain(d2)`` (for the
    paper's free-space channel, ``gain_of_distance(d2)``).
    """
    d2 = torch.arange(max_d2 + 1)
    return torch.cat([torch.zeros(1, dtype=dtype), params.mean_gain(d2, dtype)])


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
        ``[..., N, C]`` keys of the narrowest of int16, int32 and int64 that holds them (a
        narrower table is gathered with fewer cache misses).
    """
    n = d2_cells.shape[-2]
    bits = _radix_bits(n)
    top = (int(d2_cells.max()) + 2 if d2_cells.numel() else 1) << bits
    dtype = next(t for t in (torch.int16, torch.int32, torch.int64) if top <= torch.iinfo(t).max)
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

    This is the one place a reward is made; ``rewards`` and every env call it (or, with the
    serving UAVs and gains of the placements made ahead, ``evaluate_served``, its second half).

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
    nearest, gain = association(keys, lut)
    return evaluate_served(nearest, gain, present, cell_index, params, assoc_dtype)


def association(keys: torch.Tensor, lut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The first half of ``evaluate``, eq. (9): each user cell's serving UAV and its gain.

    Both depend on the UAVs' cells only (not on who is present), so a simulator can make them
    once for every placement and gather them per slot.

    Args:
        keys: ``[..., N, C]`` association keys from ``association_keys``.
        lut: Gain table from ``gain_lut``.

    Returns:
        ``nearest [..., C]`` 0-based serving UAV (the keys' integer dtype) and
        ``gain [..., C]`` its mean gain to the cell (``lut``'s dtype).
    """
    bits = _radix_bits(keys.shape[-2])
    best = keys.amin(dim=-2)
    lut_index = best >> bits
    if lut_index.dtype == torch.int16:  # index_select takes int32 and int64 indices only
        lut_index = lut_index.int()
    gain = lut.index_select(0, lut_index.reshape(-1)).view(best.shape)
    return best & ((1 << bits) - 1), gain


def evaluate_served(
    nearest: torch.Tensor,
    gain: torch.Tensor,
    present: torch.Tensor,
    cell_index: torch.Tensor,
    params: ChannelParams,
    assoc_dtype: torch.dtype = torch.int64,
) -> RewardBreakdown:
    """The second half of ``evaluate``: the slot's rewards once ``association`` is known.

    Args:
        nearest: ``[..., C]`` integer serving UAV of every user cell (``association``).
        gain: ``[..., C]`` its gain (``association``).
        present: ``[..., C]`` bool user presence (leading dims broadcast as in ``evaluate``).
        cell_index: ``[..., N]`` integer cell encoding of the UAVs (for collisions).
        params: Channel parameters.
        assoc_dtype: Integer dtype of ``assoc``.

    Returns:
        The ``RewardBreakdown`` of the slot.
    """
    n_uavs = cell_index.shape[-1]
    # Presence may carry more leading dims than the placements (many draws for one placement).
    if nearest.shape == present.shape:  # one slot of one env: no broadcasting to work out
        shape = nearest.shape
    else:
        shape = torch.broadcast_shapes(nearest.shape, present.shape)
        nearest, gain = nearest.expand(shape), gain.expand(shape)
    present = present.bool().expand(shape).contiguous()
    # Arithmetic masking (a bool viewed as int8 is 0/1) instead of torch.where or masked_fill:
    # several times faster on CPU at these sizes.
    small = torch.int8 if n_uavs < 128 else torch.int32
    flag = present.view(torch.int8) if small is torch.int8 else present.to(small)
    assoc = ((nearest.to(small) + 1) * flag - 1).to(assoc_dtype)
    return _breakdown(_served_total(nearest, gain, present, n_uavs), assoc, cell_index, params)


def _served_total(
    nearest: torch.Tensor, gain: torch.Tensor, present: torch.Tensor, n_uavs: int
) -> torch.Tensor:
    """Each UAV's summed gain from the present users it serves: ``[..., N]``.

    ``nearest``, ``gain`` and ``present`` broadcast against each other (``[..., C]``).
    """
    # An absent user's gain is +0.0, the lut's "no user" entry. The bool viewed as int8 (0/1)
    # multiplies to the same values several times faster than the bool itself on CPU.
    served = gain * (present.view(torch.int8) if present.dtype is torch.bool else present)
    total = served.new_zeros((*served.shape[:-1], n_uavs))
    # Absent users carry zero gain, so adding them to their nearest UAV changes nothing.
    total.scatter_add_(-1, nearest.long().expand(served.shape), served)
    return total


def central_served(
    nearest: torch.Tensor,
    gain: torch.Tensor,
    present: torch.Tensor,
    cell_index: torch.Tensor,
    params: ChannelParams,
) -> torch.Tensor:
    """``evaluate_served(...).central`` alone: eq. (7) once ``association`` is known.

    The same values bit for bit, for callers that need nothing else (the oracles' expected
    rewards of many placements under many draws): the served gains are made by broadcasting
    instead of first expanding every input to the draws' shape, and no ``assoc`` is built.

    Args:
        nearest: ``[..., C]`` integer serving UAV of every user cell (``association``).
        gain: ``[..., C]`` its gain (``association``).
        present: ``[..., C]`` bool user presence (leading dims broadcast against the others).
        cell_index: ``[..., N]`` integer cell encoding of the UAVs (for collisions).
        params: Channel parameters.

    Returns:
        ``[...]`` the centralized reward of the broadcast shape.
    """
    total = _served_total(nearest, gain, present.bool(), cell_index.shape[-1])
    return central_reward(rate_of_gain(total, params), shared_cells(cell_index), params)


def _sum_rate(rate: torch.Tensor) -> torch.Tensor:
    """``rate.sum(-1)``: the sum-rate of ``[..., N]`` UAV rates.

    Two UAVs' rates as one addition, the same value (a sum of two numbers is their sum; the two
    could differ only in the sign of a zero from two -0.0 rates, and a rate ``log2(1 + x)`` with
    ``x >= 0`` is never -0.0), because CPU reductions over a 2-wide last axis run an order of
    magnitude slower than the addition of its two columns.
    """
    if rate.shape[-1] == 2:
        return rate[..., 0] + rate[..., 1]
    return rate.sum(-1)


def _breakdown(
    total: torch.Tensor, assoc: torch.Tensor, cell_index: torch.Tensor, params: ChannelParams
) -> RewardBreakdown:
    """Rates, collisions and eqs. (7) and (20) from each UAV's served gain ``[..., N]``."""
    rate = rate_of_gain(total, params)
    shared, collision = _shared_and_collision(cell_index)
    sum_rate = _sum_rate(rate)
    return RewardBreakdown(
        central=_central_reward(sum_rate, collision, params),
        per_uav=per_uav_reward(rate, shared, params),
        rate=rate,
        assoc=assoc,
        shared=shared,
        sum_rate=sum_rate,
        collision=collision,
    )


def serving_uav(keys: torch.Tensor) -> torch.Tensor:
    """The UAV of highest mean gain (the nearest, ties to the lowest index) of every user.

    Args:
        keys: ``[..., N, C]`` keys from ``association_keys``.

    Returns:
        ``[..., C]`` int64 0-based UAV indices.
    """
    bits = _radix_bits(keys.shape[-2])
    return (keys.amin(dim=-2) & ((1 << bits) - 1)).long()


def evaluate_gains(
    gains: torch.Tensor,
    present: torch.Tensor,
    cell_index: torch.Tensor,
    params: ChannelParams,
    assoc_dtype: torch.dtype = torch.int64,
    serving: torch.Tensor | None = None,
) -> RewardBreakdown:
    """All rewards of one slot from float gains: the general path of ``evaluate``.

    For gains that are not a strictly falling function of the distance (small-scale fading, or
    a mean-gain model that is not monotone), where the integer keys cannot find the UAV of
    highest gain. Association (eq. 9): each present user joins the UAV of highest gain, ties
    to the lowest index (``argmax`` returns the first maximum), unless ``serving`` fixes it
    (e.g. ``serving_uav`` of the keys for ``association="highest_mean_gain"``). With the
    free-space gains of a grid this gives exactly what ``evaluate`` gives (tested).

    Args:
        gains: ``[..., N, C]`` gain between every UAV and every user cell (of this slot).
        present: ``[..., C]`` bool user presence (leading dims broadcast against the gains').
        cell_index: ``[..., N]`` integer cell encoding of the UAVs (for collisions).
        params: Channel parameters (SNR scale, penalties).
        assoc_dtype: Integer dtype of ``assoc``.
        serving: ``[..., C]`` int64 serving UAV of every user, or None for highest gain.

    Returns:
        The ``RewardBreakdown`` of the slot.
    """
    n_uavs = gains.shape[-2]
    nearest = gains.argmax(dim=-2) if serving is None else serving.long()
    shape = torch.broadcast_shapes(nearest.shape, present.shape)
    nearest = nearest.expand(shape)
    present = present.bool().expand(shape)
    served = gains.expand(*shape[:-1], n_uavs, shape[-1]).gather(-2, nearest.unsqueeze(-2))
    served = served.squeeze(-2) * present.to(gains.dtype)
    total = served.new_zeros((*shape[:-1], n_uavs))
    total.scatter_add_(-1, nearest.contiguous(), served.contiguous())
    assoc = torch.where(present, nearest, torch.full_like(nearest, -1)).to(assoc_dtype)
    return _breakdown(total, assoc, cell_index, params)


def uniform_of_words(words: torch.Tensor) -> torch.Tensor:
    """float64 uniforms in (0, 1) from int64 random words: ``(top 53 bits + 0.5) / 2^53``."""
    return (((words >> 11) & ((1 << 53) - 1)).to(torch.float64) + 0.5) * 2.0**-53


def fading_power(
    words: torch.Tensor, kind: str, rician_k: float = 1.0, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Small-scale fading powers ``|h|^2`` with ``E|h|^2 = 1``, from random int64 words.

    * ``"rayleigh"``: ``h ~ CN(0, 1)``, so ``|h|^2 = -ln u`` (exponential).
    * ``"rician"``: ``h = sqrt(K / (K + 1)) + sqrt(1 / (K + 1)) * CN(0, 1)``, the complex normal
      by Box-Muller from two uniforms; K = 0 is Rayleigh.

    Args:
        words: ``[..., 2]`` int64 words (the second is used by Rician only).
        kind: ``"rayleigh"`` or ``"rician"``.
        rician_k: K factor (linear) for Rician.
        dtype: Floating dtype of the result.

    Returns:
        ``[...]`` powers.

    Raises:
        ValueError: For another ``kind``.
    """
    u = uniform_of_words(words)
    if kind == "rayleigh":
        return (-torch.log(u[..., 0])).to(dtype)
    if kind == "rician":
        radius = torch.sqrt(-torch.log(u[..., 0]))  # |CN(0, 1)| is Rayleigh with E r^2 = 1
        angle = 2.0 * math.pi * u[..., 1]
        los = math.sqrt(rician_k / (rician_k + 1.0))
        scatter = math.sqrt(1.0 / (rician_k + 1.0))
        re = los + scatter * radius * torch.cos(angle)
        im = scatter * radius * torch.sin(angle)
        return (re.square() + im.square()).to(dtype)
    raise ValueError(f"fading kind must be 'rayleigh' or 'rician', got {kind!r}")


def shared_cells(cell_index: torch.Tensor) -> torch.Tensor:
    """Which UAVs share their cell with at least one other UAV.

    Args:
        cell_index: ``[..., N]`` any integer encoding of the UAV cells (equal iff same cell).

    Returns:
        ``[..., N]`` bool.
    """
    if cell_index.shape[-1] == 2:  # two UAVs share a cell with each other or not at all
        same = cell_index[..., 0] == cell_index[..., 1]
        return torch.stack((same, same), dim=-1)
    # Compare with the UAV axes in front and the batch innermost: broadcasting over two tiny
    # trailing axes is an order of magnitude slower on CPU.
    lead = cell_index.movedim(-1, 0).contiguous()
    n = lead.shape[0]
    if lead.is_floating_point() or lead.dtype == torch.bool or n > torch.iinfo(lead.dtype).max:
        same = lead.unsqueeze(1) == lead.unsqueeze(0)
        return (same.sum(1) > 1).movedim(0, -1)
    # Equal as 0/1 in the cells' own integer type, and counted in it: on CPU a comparison that
    # writes bool runs element by element, and a bool sum accumulates in int64.
    same = torch.empty((n, n, *lead.shape[1:]), dtype=lead.dtype, device=lead.device)
    torch.eq(lead.unsqueeze(1), lead.unsqueeze(0), out=same)
    return (same.sum(1, dtype=lead.dtype) > 1).movedim(0, -1)


def _shared_and_collision(cell_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``shared_cells(cell_index)`` and ``shared.any(-1)``: ``[..., N]`` and ``[...]`` bool.

    Two UAVs collide exactly when they share their cell, so the collision is the first UAV's
    flag, without a reduction over a 2-wide axis (slow on CPU).
    """
    shared = shared_cells(cell_index)
    return shared, shared[..., 0] if cell_index.shape[-1] == 2 else shared.any(-1)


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
    return _central_reward(_sum_rate(rate), shared.any(-1), params)


def _central_reward(
    sum_rate: torch.Tensor, collision: torch.Tensor, params: ChannelParams
) -> torch.Tensor:
    """Eq. (7) from the summed rates ``[...]`` and the collisions ``[...]``."""
    return sum_rate.masked_fill(collision, params.collision_penalty)


def per_uav_reward(rate: torch.Tensor, shared: torch.Tensor, params: ChannelParams) -> torch.Tensor:
    """Decentralized reward, eq. (20): ``rate_i`` unless UAV i shares its cell, else -5.

    Args:
        rate: ``[..., N]`` UAV rates.
        shared: ``[..., N]`` bool from ``shared_cells``.
        params: Channel parameters.

    Returns:
        ``[..., N]`` reward of each UAV.
    """
    return rate.masked_fill(shared, params.local_collision_penalty)


def rewards(
    cells: torch.Tensor,
    users: torch.Tensor,
    params: ChannelParams | None = None,
    dtype: torch.dtype = torch.float32,
) -> RewardBreakdown:
    """Rewards of UAVs at ``cells`` for the users of a full presence map (eqs. 7-9, 20).

    On the mean gains of ``params`` (its ``mean_gain``, which must fall with distance), without
    small-scale fading: ``evaluate_gains`` takes drawn gains.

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
    return dataclasses.replace(out, assoc=out.assoc.reshape(*lead, nx, ny))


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
