"""The built-in channel models: the paper's free space and probabilistic line of sight.

A channel model subclasses ``deepnoma.physics.ChannelModel`` (the abstract contract: the keys
every model shares) and implements ``mean_gain``, which maps squared horizontal cell distances
to mean gains; ``register_channel_model`` makes it a config choice. The formulas live in
``deepnoma.physics``; these classes hold their parameters.

* ``free_space`` (``physics.FreeSpaceChannel``, the default): ``h = 1 / d^alpha`` (eqs. 8, 11).
* ``los`` (``LosChannel``): the air-to-ground model of Al-Hourani, Kandeepan and Lardner,
  "Optimal LAP altitude for maximum coverage" (IEEE Wireless Commun. Lett., 2014): line of sight
  with probability ``1 / (1 + a * exp(-b * (theta - a)))`` at elevation ``theta`` (degrees),
  excess losses ``eta_LoS`` / ``eta_NLoS`` dB on top of the free-space loss, and the mean gain
  the expectation over the two.

Fading (``fading: none | rayleigh | rician``) and ``association`` are fields of every model.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import torch
from pydantic import Field

from deepnoma import physics
from deepnoma.physics import ChannelModel, ChannelParams, FreeSpaceChannel
from deepnoma.scenario.registry import CHANNEL_MODELS, register_channel_model

__all__ = ["ChannelModel", "ChannelParams", "FreeSpaceChannel", "LosChannel"]

CHANNEL_MODELS.base = ChannelModel
register_channel_model(FreeSpaceChannel)

_Loss = Field(None, ge=0.0, le=100.0)


@register_channel_model
class LosChannel(FreeSpaceChannel):
    """Probabilistic line-of-sight air-to-ground channel (``model: los``).

    The free-space gain of the 3-D distance (so ``path_loss_exponent``, which it reads and
    lists in ``inherited_keys``) times the expected excess loss. Every ``ChannelModel`` key,
    ``path_loss_exponent``, and:

    Attributes:
        model: ``"los"``.
        environment: Preset of ``(a, b, eta_LoS, eta_NLoS)`` (``physics.LOS_ENVIRONMENTS``):
            ``suburban`` (4.88, 0.43, 0.1, 21 dB), ``urban`` (9.61, 0.16, 1, 20 dB),
            ``dense_urban`` (12.08, 0.11, 1.6, 23 dB), ``highrise_urban`` (27.23, 0.08, 2.3,
            34 dB).
        los_a: Overrides the environment's a.
        los_b: Overrides b.
        eta_los_db: Overrides the LoS excess loss (dB).
        eta_nlos_db: Overrides the NLoS excess loss (dB).
    """

    inherited_keys: ClassVar[tuple[str, ...]] = ("path_loss_exponent",)
    peak_formula: ClassVar[str] = "the mean gain of channel model 'los' directly below a UAV"
    peak_fix: ClassVar[str] = (
        "lower tx_power_dbm or path_loss_exponent, or raise noise_dbm, altitude_m or the "
        "excess losses"
    )

    model: Literal["los"] = "los"  # type: ignore[assignment]
    environment: Literal["suburban", "urban", "dense_urban", "highrise_urban"] = "urban"
    los_a: float | None = Field(None, gt=0.0, le=1e3)
    los_b: float | None = Field(None, gt=0.0, le=10.0)
    eta_los_db: float | None = _Loss
    eta_nlos_db: float | None = _Loss

    def _peak_keys(self) -> tuple[str, ...]:
        return ("tx_power_dbm", "noise_dbm", "altitude_m", "path_loss_exponent", "environment")

    @property
    def los_parameters(self) -> tuple[float, float, float, float]:
        """``(a, b, eta_los_db, eta_nlos_db)``: the environment's, with the overrides."""
        a, b, los, nlos = physics.LOS_ENVIRONMENTS[self.environment]
        return (
            a if self.los_a is None else self.los_a,
            b if self.los_b is None else self.los_b,
            los if self.eta_los_db is None else self.eta_los_db,
            nlos if self.eta_nlos_db is None else self.eta_nlos_db,
        )

    def mean_gain(self, d2_cells: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``physics.los_mean_gain`` with this model's parameters: ``[...]`` -> ``[...]``."""
        return physics.los_mean_gain(d2_cells, self, *self.los_parameters, dtype=dtype)
