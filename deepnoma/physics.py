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

Which rule applies, and the reward family:
    * ``choose_path`` decides, once per channel and grid, the ``PathRule``: *keyed* (no fading
      and a mean gain falling with distance: eq. (9) on exact integer keys and a gain table)
      or *float* (float gains, fading included). ``GainPath`` holds the rule and the tables it
      reads for one grid, and makes eq. (9) of every joint placement (``placement_tables``);
      the simulator steps on it, the oracles evaluate placements on it, ``rewards`` asks the
      rule, so no caller decides it again.
    * Eq. (9), the association, has one function per path: ``association`` (keys and gain
      table) and ``gain_association`` (float gains, or a fixed ``serving``).
    * ``evaluate_served`` is the one reward rule: rates, collisions, eqs. (7) and (20) once the
      association is known. Each other entry point is that rule with a reason of its own:
      ``evaluate`` (keyed association, then ``evaluate_served``: the keyed path in one call),
      ``evaluate_gains`` (``gain_association``, then ``evaluate_served``: the float path in one
      call, for the slot's drawn gains), ``central_served`` (eq. (7) alone, broadcasting
      placements over draws without expanding them, for the oracles' ``[P, M, C]``; tested
      equal to ``evaluate_served(...).central``) and ``rewards`` (UAV cells and a full presence
      map, the rule chosen for the user).
    * N = 2 shortcuts (``_sum_rate``, ``shared_cells``, ``_shared_and_collision``) compute the
      same values as the general form without a reduction over a 2-wide axis (slow on CPU);
      each is tested equal to it.

The cell size is not given by the paper. Its default of 10 m makes the per-cluster optimum of
eq. (14) the cluster centres (5, 5) and (15, 5) named in the paper; see ``ChannelModel``.
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import inspect
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, overload

import torch
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)

from deepnoma.grid import grid_cells as _grid_cells

__all__ = [
    "FADING_PEAK",
    "LOS_ENVIRONMENTS",
    "ChannelModel",
    "ChannelParams",
    "FreeSpaceChannel",
    "GainPath",
    "PathRule",
    "RewardBreakdown",
    "association",
    "association_keys",
    "central_reward",
    "central_reward_bound",
    "central_served",
    "channel_gains",
    "choose_path",
    "dbm_to_watt",
    "elevation_deg",
    "evaluate",
    "evaluate_gains",
    "evaluate_served",
    "even_split_sum_rate",
    "expected_served_gain",
    "fading_power",
    "fixed_association_keys",
    "gain_association",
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


def _shown(value: Any) -> str:
    """A key's value in a message: numbers as ``%g``, anything else as its repr."""
    return f"{value:g}" if isinstance(value, (int, float)) else repr(value)


class ChannelModel(BaseModel, abc.ABC):
    """The contract of a channel model (``scenario.channel``): the shared keys and a mean gain.

    Abstract: a channel model subclasses it, names itself in ``model`` (``model:
    Literal["<name>"] = "<name>"``), adds the keys of its own gain as fields and implements
    ``mean_gain``; ``deepnoma.scenario.register_channel_model`` makes it a config choice. The
    fields here are what every model shares, read by the physics whatever the gain: the
    geometry (``cell_size_m``, ``altitude_m``), the link budget (``tx_power_dbm``,
    ``noise_dbm``), the penalties, the fading and the association rule. The paper's model is
    ``FreeSpaceChannel`` (``model: free_space``, adding ``path_loss_exponent``); another is
    ``deepnoma.scenario.LosChannel``.

    A model may subclass another model to reuse its keys. If it overrides ``mean_gain``, the
    keys it inherits from that model (not from this base) count as unused unless it lists them
    in ``inherited_keys`` (the ones its gain reads): an unused key given in a config is refused
    with its name, the model's and the fix, and saved configs leave it out. (So a model written
    on top of free space cannot take ``path_loss_exponent`` and silently ignore it.)

    Every value is bounded so that the float32 rewards stay finite on any grid of up to
    ``MAX_USERS`` cells:

    * ``cell_size_m`` and ``altitude_m`` in [1e-3, 1e5] m.
    * ``tx_power_dbm`` in [-100, 100] dBm (0.1 pW to 10 MW) and ``noise_dbm`` in [-200, 100]
      dBm (-200 dBm is below the thermal noise of a 1 Hz band at 1 K): ``P / sigma^2`` lies in
      [1e-20, 1e30], finite and non-zero in float32 (a larger exponent overflowed
      ``dbm_to_watt``, an infinite scale made ``inf * 0 = NaN`` rates).
    * Together (the model validator): the worst case of ``P / sigma^2 * sum_k h_k``, every one
      of ``MAX_USERS`` users at the model's own peak mean gain, must stay below half the
      float32 maximum, so that ``log2(1 + snr * sum h)`` is finite (at most 128 bit/s/Hz per
      UAV). Here the peak is the gain directly below a UAV (distance 0: the peak of every
      gain that falls with distance); a scenario checks the peak over its grid's distances
      too (``float32_problem``).
    * Penalties in [-1e6, 0]: a penalty, never a bonus, small enough for discounted returns.

    Attributes:
        cell_size_m: Side of one grid cell in metres. The paper gives none; 10 m is our choice
            (it puts the eq. 14 optimum on the cluster centres, as the paper reports).
        altitude_m: UAV flying altitude H in metres (the paper: 100 m).
        tx_power_dbm: User transmit power P in dBm (the paper: 23 dBm).
        noise_dbm: Noise power sigma^2 in dBm (the paper: -80 dBm).
        collision_penalty: Centralized reward when any two UAVs share a cell (eq. 7: -50).
        local_collision_penalty: Per-UAV reward of a UAV sharing its cell (eq. 20: -5).
        model: The model's registered name.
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

    inherited_keys: ClassVar[tuple[str, ...]] = ()
    """Keys inherited from another model that this model's own ``mean_gain`` reads."""

    unused_keys: ClassVar[frozenset[str]] = frozenset()
    """Keys the model inherits but its gain does not read (derived; refused when given)."""

    peak_formula: ClassVar[str | None] = None
    """How messages name the model's peak gain (None: "the peak mean gain of channel model
    '<model>'"; a model may say it by its keys)."""

    peak_fix: ClassVar[str] = (
        "lower tx_power_dbm or raise noise_dbm, or change the keys of the model's mean gain"
    )
    """How messages say to bring the peak SNR down."""

    cell_size_m: float = Field(10.0, ge=1e-3, le=1e5)
    altitude_m: float = Field(100.0, ge=1e-3, le=1e5)
    tx_power_dbm: float = Field(23.0, ge=-100.0, le=100.0)
    noise_dbm: float = Field(-80.0, ge=-200.0, le=100.0)
    collision_penalty: float = Field(-50.0, ge=-1e6, le=0.0)
    local_collision_penalty: float = Field(-5.0, ge=-1e6, le=0.0)
    model: str
    fading: Literal["none", "rayleigh", "rician"] = "none"
    rician_k: float | None = Field(None, ge=0.0, le=1e4)
    association: Literal["highest_gain", "highest_mean_gain"] = "highest_gain"

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        """Derive ``unused_keys``: inherited model keys that an overriding ``mean_gain`` skips.

        Raises:
            TypeError: If ``inherited_keys`` names a key the class does not inherit from
                another model.
        """
        super().__pydantic_init_subclass__(**kwargs)
        fields = set(cls.model_fields)
        own = set(inspect.get_annotations(cls)) & fields
        inherited = fields - set(ChannelModel.model_fields) - own
        listed = set(cls.__dict__.get("inherited_keys", ()))
        if listed - inherited:
            raise TypeError(
                f"{cls.__name__}.inherited_keys names {sorted(listed - inherited)}, which "
                f"{cls.__name__} does not inherit from another channel model (inherited: "
                f"{sorted(inherited) or 'none'})"
            )
        if "mean_gain" in cls.__dict__:  # a gain of its own: it reads what it lists
            cls.unused_keys = frozenset(inherited - listed)
            # Its peak is its own too: messages name it as the base does, unless it says.
            for name in ("peak_formula", "peak_fix", "_peak_keys"):
                if name not in cls.__dict__:
                    setattr(cls, name, ChannelModel.__dict__[name])
        else:  # its parent's gain: the parent's unused keys stay unused
            cls.unused_keys = frozenset(cls.unused_keys - own - listed)

    @model_validator(mode="before")
    @classmethod
    def _refuse_unused_keys(cls, data: Any) -> Any:
        if not isinstance(data, Mapping) or not cls.unused_keys:
            return data
        given = sorted(set(data) & cls.unused_keys)
        if given:
            key = given[0]
            origin = next(
                c
                for c in cls.__mro__
                if issubclass(c, ChannelModel) and key in inspect.get_annotations(c)
            )
            raise ValueError(
                f"{key}={data[key]!r} is not a key of channel model "
                f"{cls.model_fields['model'].default!r}: {cls.__name__}.mean_gain does not read "
                f"it (it is inherited from {origin.__name__}, channel model "
                f"{origin.model_fields['model'].default!r}); drop {key}, or, if "
                f"{cls.__name__}.mean_gain does read it, list it in {cls.__name__}.inherited_keys"
            )
        return data

    @model_serializer(mode="wrap")
    def _without_unused_keys(self, handler: SerializerFunctionWrapHandler) -> Any:
        data = handler(self)
        if self.unused_keys and isinstance(data, dict):
            for key in self.unused_keys:
                data.pop(key, None)
        return data

    @model_validator(mode="after")
    def _finite_in_float32(self) -> ChannelModel:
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
        below = self.mean_gain(torch.zeros(1, dtype=torch.long), torch.float64)
        problem = self.float32_problem(float(below[0]))
        if problem:
            raise ValueError(problem)
        return self

    def float32_problem(self, peak_gain: float, where: str = "") -> str | None:
        """Why ``P / sigma^2 * peak_gain`` could overflow float32 rates, or None if it cannot.

        The worst case: every one of ``MAX_USERS`` users served at ``peak_gain`` (times
        ``FADING_PEAK`` under fading). In dB, so that the check itself cannot overflow.

        Args:
            peak_gain: The model's largest mean gain (where it is checked).
            where: Where the peak was taken, for the message (e.g. ``" on the 20x10 grid"``).
        """
        if not math.isfinite(peak_gain) or peak_gain < 0:
            return (
                f"channel model {self.model!r} gives the mean gain {peak_gain!r}{where}: a mean "
                "gain must be finite and >= 0"
            )
        gain_db = 10.0 * math.log10(peak_gain) if peak_gain > 0 else -math.inf
        # Fading can multiply a gain by up to FADING_PEAK (the largest power its uniforms give).
        peak_db = (
            self.tx_power_dbm
            - self.noise_dbm
            + gain_db
            + (0.0 if self.fading == "none" else 10.0 * math.log10(FADING_PEAK))
        )
        limit_db = 10.0 * math.log10(float(torch.finfo(torch.float32).max) / 2 / self.MAX_USERS)
        if peak_db <= limit_db:
            return None
        keys = ", ".join(f"{k}={_shown(getattr(self, k))}" for k in self._peak_keys())
        formula = self.peak_formula or f"the peak mean gain of channel model {self.model!r}"
        return (
            f"P/sigma^2 * {formula} = {peak_db:.1f} dB ({keys}){where} is above "
            f"{limit_db:.1f} dB: the rates of up to {self.MAX_USERS} users near a UAV would "
            f"overflow float32; {self.peak_fix}"
        )

    def _peak_keys(self) -> tuple[str, ...]:
        """The keys the peak-SNR message shows (the link budget, and the model's own)."""
        own = tuple(k for k in type(self).model_fields if k not in ChannelModel.model_fields)
        return ("tx_power_dbm", "noise_dbm", *(k for k in own if k not in self.unused_keys))

    @property
    def snr_scale(self) -> float:
        """P / sigma^2 as a linear ratio (the paper: 1.995e10)."""
        return dbm_to_watt(self.tx_power_dbm) / dbm_to_watt(self.noise_dbm)

    @abc.abstractmethod
    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Mean power gain at integer squared horizontal cell distances ``[...]`` -> ``[...]``.

        It must depend on the distance only (the simulator tabulates it per distance), be
        finite and >= 0, and be computed in float64 before the cast to ``dtype``.
        """


class FreeSpaceChannel(ChannelModel):
    """The paper's channel (``model: free_space``): ``h = 1 / d^alpha`` (eqs. 8, 11).

    Build it from plain values (every field has the paper's value as its default)::

        FreeSpaceChannel()                               # the paper: 23 dBm, -80 dBm, 100 m
        FreeSpaceChannel(tx_power_dbm=20.0, cell_size_m=5.0)

    or from a preset in ``configs/`` (through the config loader)::

        from deepnoma.config.loader import channel_params_from_preset
        channel_params_from_preset("paper_2uav")

    Every ``ChannelModel`` key, and:

    Attributes:
        model: ``"free_space"``.
        path_loss_exponent: alpha in h = 1 / d^alpha (the paper, eq. 8: 2), in (0, 10]: the
            largest gain ``altitude_m^-alpha`` is at most 1e30, and ``d^-alpha`` at any
            distance is computed in float64 from a squared distance that neither overflows
            nor reaches 0.
    """

    peak_formula: ClassVar[str] = "altitude_m^-path_loss_exponent"
    peak_fix: ClassVar[str] = (
        "lower tx_power_dbm or path_loss_exponent, or raise noise_dbm or altitude_m"
    )

    model: Literal["free_space"] = "free_space"
    path_loss_exponent: float = Field(2.0, gt=0, le=10.0)

    def _peak_keys(self) -> tuple[str, ...]:
        return ("tx_power_dbm", "noise_dbm", "altitude_m", "path_loss_exponent")

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """The free-space gain of eqs. (8) and (11) (``gain_of_distance``): ``[...]`` gains."""
        return gain_of_distance(d2_cells, self, dtype)


ChannelParams = FreeSpaceChannel
"""The paper's channel under its former name (``FreeSpaceChannel``); ``ChannelModel`` is the
contract every channel model follows."""


FADING_PEAK = 100.0
"""Bound on a fading power ``|h|^2`` drawn by ``fading_power`` from 53-bit uniforms.

The uniforms are at least ``2^-54``, so ``-ln u`` stays below 38: Rayleigh powers are below
38, Rician ones below ``(sqrt(K/(K+1)) + sqrt(38/(K+1)))^2``, which is 38 at most (K = 0).
``ChannelModel`` keeps float32 rates finite under this bound.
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
    params: FreeSpaceChannel,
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


def gain_falls_with_distance(params: ChannelModel, max_d2: int) -> bool:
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
    d2_cells: torch.Tensor, params: FreeSpaceChannel, dtype: torch.dtype = torch.float32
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
    params: ChannelModel,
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


def gain_lut(max_d2: int, params: ChannelModel, dtype: torch.dtype = torch.float32) -> torch.Tensor:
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
    params: ChannelModel,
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
    params: ChannelModel,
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
    params: ChannelModel,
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
    total: torch.Tensor, assoc: torch.Tensor, cell_index: torch.Tensor, params: ChannelModel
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


def gain_association(
    gains: torch.Tensor, serving: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. (9) on float gains: each user cell's serving UAV and its gain (the float path).

    The UAV of highest gain, ties to the lowest index (``argmax`` returns the first maximum),
    unless ``serving`` fixes it (e.g. ``serving_uav`` of the keys for
    ``association="highest_mean_gain"``): what ``association`` gives from the keys, for gains
    that are not a strictly falling function of the distance.

    Args:
        gains: ``[..., N, C]`` gain between every UAV and every user cell.
        serving: ``[..., C]`` serving UAV of every user (leading dims broadcast against the
            gains'), or None for the highest gain.

    Returns:
        ``nearest [..., C]`` int64 serving UAV and ``gain [..., C]`` its gain to the cell, of
        the broadcast leading shape.
    """
    nearest = gains.argmax(dim=-2) if serving is None else serving.long()
    if nearest.shape[:-1] != gains.shape[:-2]:  # a serving of other leading dims: broadcast
        n_uavs, c = gains.shape[-2:]
        shape = torch.broadcast_shapes(nearest.shape, (*gains.shape[:-2], c))
        nearest, gains = nearest.expand(shape), gains.expand(*shape[:-1], n_uavs, c)
    return nearest, gains.gather(-2, nearest.unsqueeze(-2)).squeeze(-2)


def evaluate_gains(
    gains: torch.Tensor,
    present: torch.Tensor,
    cell_index: torch.Tensor,
    params: ChannelModel,
    assoc_dtype: torch.dtype = torch.int64,
    serving: torch.Tensor | None = None,
) -> RewardBreakdown:
    """All rewards of one slot from float gains: ``gain_association``, then ``evaluate_served``.

    The float path (``PathRule``): for gains that are not a strictly falling function of the
    distance (small-scale fading, or a mean-gain model that is not monotone), where the integer
    keys cannot find the UAV of highest gain. With the free-space gains of a grid this gives
    exactly what ``evaluate`` gives (tested).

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
    nearest, gain = gain_association(gains, serving)
    return evaluate_served(nearest, gain, present, cell_index, params, assoc_dtype)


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


def central_reward(rate: torch.Tensor, shared: torch.Tensor, params: ChannelModel) -> torch.Tensor:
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
    sum_rate: torch.Tensor, collision: torch.Tensor, params: ChannelModel
) -> torch.Tensor:
    """Eq. (7) from the summed rates ``[...]`` and the collisions ``[...]``."""
    return sum_rate.masked_fill(collision, params.collision_penalty)


def central_reward_bound(
    params: ChannelModel, n_uavs: int, n_user_cells: int, max_d2: int
) -> float:
    """A bound on ``|eq. (7)|`` over every slot: ``max(|collision_penalty|, N log2(1 + s C g))``.

    A slot's reward is the collision penalty or the sum of ``N`` UAV rates ``log2(1 + P/sigma^2
    g_i)``, each UAV's served gain ``g_i`` at most the sum over every candidate cell (one user
    each) of the largest gain ``g``: the largest mean gain of the grid's distances, times
    ``FADING_PEAK`` under fading. A discounted return is then within ``bound / (1 - gamma)``.

    Args:
        params: Channel parameters.
        n_uavs: N.
        n_user_cells: C, the candidate user cells.
        max_d2: The largest squared cell distance of the grid.
    """
    peak = float(params.mean_gain(torch.arange(max_d2 + 1), torch.float64).max())
    if params.fading != "none":
        peak *= FADING_PEAK
    rate = rate_of_gain(n_user_cells * peak, params)
    return max(abs(float(params.collision_penalty)), n_uavs * rate)


def per_uav_reward(rate: torch.Tensor, shared: torch.Tensor, params: ChannelModel) -> torch.Tensor:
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
    params: ChannelModel | None = None,
    dtype: torch.dtype = torch.float32,
) -> RewardBreakdown:
    """Rewards of UAVs at ``cells`` for the users of a full presence map (eqs. 7-9, 20).

    On the mean gains of ``params`` (its ``mean_gain``), without small-scale fading
    (``evaluate_gains`` takes drawn gains), by the rule ``choose_path`` picks for them: the
    association keys when the mean gain falls with distance, the mean gains otherwise.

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
    params = params or FreeSpaceChannel()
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
    d2 = squared_cell_distance(cells, torch.stack([gx, gy], -1).view(-1, 2))  # [..., N, C]
    present = users.reshape(*users.shape[:-2], nx * ny).bool()
    lead = torch.broadcast_shapes(d2.shape[:-2], present.shape[:-1])
    cell_index = (cells[..., 0] - 1) * ny + cells[..., 1] - 1
    max_d2 = (nx - 1) ** 2 + (ny - 1) ** 2
    lut = gain_lut(max_d2, params, dtype).to(cells.device)
    present, cell_index = present.expand(*lead, nx * ny), cell_index.expand(*lead, cells.shape[-2])
    if choose_path(params, max_d2).mean().keyed:
        keys = association_keys(d2)
        out = evaluate(keys.expand(*lead, *keys.shape[-2:]), present, cell_index, lut, params)
    else:  # the mean gains of every (UAV, cell), eq. (9) by the highest
        gains = lut[d2 + 1]
        out = evaluate_gains(gains.expand(*lead, *gains.shape[-2:]), present, cell_index, params)
    return dataclasses.replace(out, assoc=out.assoc.reshape(*lead, nx, ny))


def expected_served_gain(
    uav_cells: torch.Tensor,
    user_cells: torch.Tensor,
    presence_prob: torch.Tensor,
    params: ChannelModel,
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


@overload
def rate_of_gain(total_gain: torch.Tensor, params: ChannelModel) -> torch.Tensor: ...


@overload
def rate_of_gain(total_gain: float, params: ChannelModel) -> float: ...


def rate_of_gain(total_gain: torch.Tensor | float, params: ChannelModel) -> torch.Tensor | float:
    """``log2(1 + P/sigma^2 * g)`` for a total served gain ``g`` (tensor or float)."""
    if isinstance(total_gain, torch.Tensor):
        return torch.log2(1.0 + params.snr_scale * total_gain)
    return math.log2(1.0 + params.snr_scale * total_gain)


# ---------------------------------------------------------------------- which rule applies
@dataclass(frozen=True)
class PathRule:
    """Which rule gives eq. (9)'s association and the served gains of a channel on a grid.

    Decided once per scenario by ``choose_path``; the simulator, the oracles and ``rewards``
    all read it, so none decides it again.

    * **keyed** (no fading, and the mean gain falls strictly with distance): the UAV of highest
      gain is the nearest, found exactly by the integer ``association_keys``; its gain comes
      from the ``gain_lut`` (``association``, then ``evaluate_served``). Its results are a
      function of the placement, so they can be tabulated for every placement
      (``GainPath.placement_tables``): the *tabulated* schedule of the same rule.
    * **float** (fading, or a mean gain that does not fall with distance): float gains
      ``[..., N, C]`` (``GainPath.gains_at``) and ``gain_association`` on them, the serving
      UAV chosen by ``serving``.

    Attributes:
        monotone: The mean gain falls strictly over the grid's squared distances.
        fading: The channel's fading (``"none"``, ``"rayleigh"``, ``"rician"``).
        association: The channel's association rule.
    """

    monotone: bool
    fading: str
    association: str

    @property
    def keyed(self) -> bool:
        """Whether the integer-key path computes eq. (9) exactly."""
        return self.monotone and self.fading == "none"

    @property
    def kind(self) -> Literal["keyed", "float"]:
        """``"keyed"`` or ``"float"``."""
        return "keyed" if self.keyed else "float"

    @property
    def deterministic(self) -> bool:
        """Whether the gains are a function of the placement (no fading).

        Then eq. (9) of every placement is too, and the oracles' expectations over the users
        are exact.
        """
        return self.fading == "none"

    @property
    def serving(self) -> Literal["slot_gains", "keys", "mean_gains"]:
        """Who serves a user on the float path.

        ``"slot_gains"``: the UAV of highest gain in the slot, fading included
        (``association="highest_gain"``). ``"keys"``: the nearest UAV (highest mean gain of a
        gain falling with distance), from the keys. ``"mean_gains"``: the UAV of highest mean
        gain, from the mean gains (a gain that does not fall with distance).
        """
        if self.association == "highest_gain":
            return "slot_gains"
        return "keys" if self.monotone else "mean_gains"

    def mean(self) -> PathRule:
        """The rule of the same channel on its mean gains (no fading): what ``rewards`` uses."""
        return dataclasses.replace(self, fading="none")


def choose_path(params: ChannelModel, max_d2: int) -> PathRule:
    """The ``PathRule`` of a channel on a grid whose squared cell distances reach ``max_d2``."""
    return PathRule(
        monotone=gain_falls_with_distance(params, max_d2),
        fading=params.fading,
        association=params.association,
    )


_FADING_LANES = {"none": 0, "rayleigh": 1, "rician": 2}
"""Random words per (UAV, user) and slot that ``fading_power`` reads, by fading kind."""


class GainPath:
    """The gain and association path of one channel, grid and set of user cells.

    Holds the ``PathRule`` and the tables its rule reads, each made once: the association keys
    of every (UAV slot, cell) against every user cell, the gain table of every distance and the
    mean gains of every (cell, user cell) for the float path; it makes eq. (9)'s serving UAV
    and gain of every user cell for every joint placement on request (``placement_tables``).
    The simulator steps on it and the oracles evaluate placements on it, so both take the same
    rule from the same tables.

    Args:
        params: The channel.
        nx: Cells along x.
        ny: Cells along y.
        user_cells: ``[C, 2]`` 1-based candidate user cells (on the device to use).
        n_uavs: N.
        dtype: Floating dtype of the gains.

    Attributes:
        rule: The ``PathRule``.
        keyed: ``rule.keyed``.
        lut: ``[max_d2 + 2]`` gain table (``gain_lut``) of the grid's squared distances.
        fading_lanes: Random words per (UAV, user) pair and slot for fading (0 without).
        fading_words: Random words per copy and slot for fading: ``N * C * fading_lanes``.
    """

    def __init__(
        self,
        params: ChannelModel,
        nx: int,
        ny: int,
        user_cells: torch.Tensor,
        n_uavs: int,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        dev = user_cells.device
        self.params, self.nx, self.ny, self.n_uavs, self.dtype = params, nx, ny, n_uavs, dtype
        self.n_cells = nx * ny
        self.cells = _grid_cells(nx, ny, dev)
        self.user_cells = user_cells
        # Association keys of every (UAV slot n, cell g) against every user cell, laid out
        # [N * G, C] so one index_select gathers all UAVs' keys ([N, B, C]).
        d2 = squared_cell_distance(self.cells, user_cells)  # [G, C]
        keys = association_keys(d2.unsqueeze(-2).expand(-1, n_uavs, -1))
        self._key_table = keys.transpose(0, 1).reshape(n_uavs * self.n_cells, -1).contiguous()
        self._key_offset = torch.arange(n_uavs, device=dev) * self.n_cells
        self.max_d2 = (nx - 1) ** 2 + (ny - 1) ** 2
        self.lut = gain_lut(self.max_d2, params, dtype).to(dev)
        self.rule = choose_path(params, self.max_d2)
        self.keyed = self.rule.keyed
        self._serving = self.rule.serving
        # [G, C] mean gain of every (UAV cell, user cell): the float path's, made here.
        self._mean_table = None if self.keyed else self.lut[d2 + 1]
        self.fading_lanes = _FADING_LANES[params.fading]
        self.fading_words = n_uavs * user_cells.shape[0] * self.fading_lanes

    def with_dtype(self, dtype: torch.dtype) -> GainPath:
        """The same path with gains in ``dtype`` (the keys shared, the gain tables made anew)."""
        if dtype == self.dtype:
            return self
        other = copy.copy(self)
        other.dtype = dtype
        other.lut = gain_lut(self.max_d2, self.params, dtype).to(self.lut.device)
        other._mean_table = None
        if self._mean_table is not None:  # the float path's, made ahead as in the constructor
            other.mean_gains_at(self.cells.new_zeros(1, self.n_uavs))
        return other

    @property
    def key_table(self) -> torch.Tensor:
        """``[N * G, C]`` association keys of UAV slot n at cell g (row ``n G + g``).

        The table ``keys_at`` gathers from, for a caller that reads it whole (the compiled
        one-copy step, ``deepnoma.compiled.world``).
        """
        return self._key_table

    # ------------------------------------------------------------------ what each rule reads
    def keys_at(self, index: torch.Tensor) -> torch.Tensor:
        """Association keys (``association_keys``) of UAVs at given cells.

        Args:
            index: ``[..., N]`` 0-based flat cells.

        Returns:
            ``[..., N, C]`` keys against the user cells, gathered from a table (the memory
            layout puts the UAV axis outermost, which makes the min over UAVs fast).
        """
        n = self.n_uavs
        lead = index.shape[:-1]
        rows = (index.reshape(-1, n) + self._key_offset).t().reshape(-1)
        keys = self._key_table.index_select(0, rows).view(n, -1, self._key_table.shape[-1])
        return keys.permute(1, 0, 2).view(*lead, n, -1)

    def mean_gains_at(self, index: torch.Tensor) -> torch.Tensor:
        """Mean gains of UAVs at ``index`` (``[..., N]``) to every user cell: ``[..., N, C]``."""
        if self._mean_table is None:
            d2 = squared_cell_distance(self.cells, self.user_cells)
            self._mean_table = self.lut[d2 + 1]
        mean = self._mean_table.index_select(0, index.reshape(-1))
        return mean.view(*index.shape, -1)

    def gains_at(self, index: torch.Tensor, words: torch.Tensor | None = None) -> torch.Tensor:
        """Gains of UAVs at ``index`` (``[B, N]``) to every user cell: ``[B, N, C]``.

        The mean gains, times the fading powers drawn from ``words`` (``[B, >= fading_words]``
        int64, the slot's fading words) when there is fading.
        """
        mean = self.mean_gains_at(index)
        if words is None or not self.fading_lanes:
            return mean
        b, n, c = mean.shape
        lanes = words[:, : n * c * self.fading_lanes].reshape(b, n, c, self.fading_lanes)
        k = self.params.rician_k or 0.0
        return mean * fading_power(lanes, self.params.fading, k, mean.dtype)

    def serving_at(self, index: torch.Tensor) -> torch.Tensor | None:
        """The float path's serving UAV of every user cell (``PathRule.serving``): ``[..., C]``.

        None for ``"slot_gains"`` (the slot's gains decide, in ``gain_association``).
        """
        serving = self._serving
        if serving == "keys":
            return serving_uav(self.keys_at(index))
        if serving == "mean_gains":
            return self.mean_gains_at(index).argmax(-2)
        return None

    # ------------------------------------------------------------------ eq. (9) of placements
    def association(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. (9) of UAVs at ``index`` (``[..., N]``): serving UAV and gain, ``[..., C]`` each.

        By the rule's path: the keys and the gain table when keyed, the mean gains otherwise.

        Raises:
            ValueError: Under fading, where eq. (9) is not a function of the placement.
        """
        if self.keyed:
            return association(self.keys_at(index), self.lut)
        if not self.rule.deterministic:
            raise ValueError(
                f"fading={self.params.fading!r} draws the gains each slot: eq. (9) is not a "
                "function of the placement (use gains_at with the slot's words)"
            )
        return gain_association(self.mean_gains_at(index), self.serving_at(index))

    def fixed_association(
        self, index: torch.Tensor, owner: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Serving UAV and mean gain of fixed user sets (eqs. 15-16): ``[..., C]`` each.

        Args:
            index: ``[..., N]`` 0-based flat cells.
            owner: ``[C]`` designated UAV of every user cell (``fixed_association_keys``).
        """
        d2 = squared_cell_distance(self.cells[index], self.user_cells)
        return association(fixed_association_keys(d2, owner), self.lut)

    def placement_tables(self, placements: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. (9) of many placements in the compact layout a step gathers rows from.

        ``association`` of every placement, evaluated ahead: with the placements of every joint
        state (``deepnoma.actions.joint_states``), row ``s`` is joint state ``s``, so a step
        (the simulator's for large batches, or a one-copy step) gathers one row per copy
        instead of evaluating the keys.

        Args:
            placements: ``[P, N]`` 0-based flat cells.

        Returns:
            ``[P, C]`` serving UAVs (int8 below 128 UAVs) and ``[P, C]`` gains, contiguous.

        Raises:
            ValueError: Under fading (``association``).
        """
        nearest, gain = self.association(placements)
        small = torch.int8 if self.n_uavs < 128 else nearest.dtype
        return nearest.to(small).contiguous(), gain.contiguous()

    def peak_gain(self) -> float:
        """The largest mean gain at any distance of the grid (float64 arithmetic)."""
        return float(self.lut.double().max())


def even_split_sum_rate(
    n_present: torch.Tensor, n_uavs: int, gain: float, params: ChannelModel
) -> torch.Tensor:
    """``sum_i log2(1 + P/sigma^2 * gain * n_i)`` over the most even split ``n_i`` of the users.

    The largest sum-rate of ``n_present`` users each served at ``gain`` by N UAVs: the sum of
    the concave ``log2(1 + a n_i)`` over counts of a fixed total is largest when the total is
    split as evenly as possible (``oracles.even_split_bound``).

    Args:
        n_present: ``[...]`` integer numbers of users present.
        n_uavs: N.
        gain: The gain of every user (e.g. ``GainPath.peak_gain``).
        params: Channel parameters (the SNR scale).

    Returns:
        ``[...]`` float64 sum-rates.
    """
    share = torch.arange(n_uavs, device=n_present.device)
    counts = n_present.unsqueeze(-1) // n_uavs + (share < (n_present % n_uavs).unsqueeze(-1)).long()
    rate = torch.log2(1.0 + params.snr_scale * gain * counts.to(torch.float64))
    return rate.sum(-1)
