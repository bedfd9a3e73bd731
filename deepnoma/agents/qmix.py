"""QMIX: the team value as a monotonic, state-conditioned mix of the UAVs' values."""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel
from tensordict.nn import TensorDictModule
from torchrl.modules import QMixer

from deepnoma.agents.deep_common import ValueDecompositionLearner
from deepnoma.config.schema import QmixConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["QMIX"]


class QMIX(ValueDecompositionLearner):
    """QMIX on the team reward (eq. 7), mixer conditioned on ``"state"`` ``[B, 2N]``.

    Rashid et al., "QMIX: Monotonic Value Function Factorisation for Deep Multi-Agent
    Reinforcement Learning", ICML 2018; Sutton & Barto (2018), ch. 9-11. Hypernetworks map the
    global state (all UAV positions) to non-negative mixing weights, so ``Q_tot`` increases in
    every ``Q_i`` and per-UAV greedy actions maximize it.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator (sizes, device).
        seed: The learner's seed (initialization, exploration and replay sampling).
    """

    name: ClassVar[str] = "qmix"
    label: ClassVar[str] = "QMIX"
    config_class: ClassVar[type[BaseModel]] = QmixConfig
    cfg: QmixConfig

    def _mixer(self, sim: NomaSimulator) -> TensorDictModule:
        return TensorDictModule(
            QMixer(
                state_shape=(2 * sim.n_uavs,),
                mixing_embed_dim=self.cfg.mixing_embed_dim,
                n_agents=sim.n_uavs,
                device=self.device,
            ),
            in_keys=[("agents", "chosen_action_value"), "state"],
            out_keys=["chosen_action_value"],
        )
