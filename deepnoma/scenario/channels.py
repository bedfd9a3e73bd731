"""The built-in channel models: the paper's free space and probabilistic line of sight.

A channel model is a ``ChannelParams`` subclass (``deepnoma.physics``) whose ``mean_gain`` maps
squared horizontal cell distances to mean gains, registered with ``register_channel_model``.
The formulas live in ``deepnoma.physics``; these classes hold their parameters.

* ``free_space`` (``ChannelParams`` itself, the default): ``h = 1 / d^alpha`` (eqs. 8, 11).
* ``los`` (``LosChannel``): the air-to-ground model of Al-Hourani, Kandeepan and Lardner,
  "Optimal LAP altitude for maximum coverage" (IEEE Wireless Commun. Lett., 2014): line of sight
  with probability ``1 / (1 + a * exp(-b * (theta - a)))`` at elevation ``theta`` (degrees),
  excess losses ``eta_LoS`` / ``eta_NLoS`` dB on top of the free-space loss, and the mean gain
  the expectation over the two.

Fading (``fading: none | rayleigh | rician``) and ``association`` are fields of every model.
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import Field

from deepnoma import physics
from deepnoma.physics import ChannelParams
from deepnoma.scenario.registry import CHANNEL_MODELS, register_channel_model

__all__ = ["ChannelParams", "LosChannel"]

CHANNEL_MODELS.base = ChannelParams
register_channel_model(ChannelParams)

_Loss = Field(None, ge=0.0, le=100.0)


@register_channel_model
class LosChannel(ChannelParams):
    """Probabilistic line-of-sight air-to-ground channel (``model: los``).

    Every ``ChannelParams`` field, and:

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

    model: Literal["los"] = "los"  # type: ignore[assignment]
    environment: Literal["suburban", "urban", "dense_urban", "highrise_urban"] = "urban"
    los_a: float | None = Field(None, gt=0.0, le=1e3)
    los_b: float | None = Field(None, gt=0.0, le=10.0)
    eta_los_db: float | None = _Loss
    eta_nlos_db: float | None = _Loss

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
