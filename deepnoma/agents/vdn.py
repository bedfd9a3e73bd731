"""Value decomposition networks: the team value as the sum of the UAVs' values."""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel
from tensordict.nn import TensorDictModule
from torchrl.modules import VDNMixer

from deepnoma.agents.deep_common import ValueDecompositionLearner
from deepnoma.config.schema import VdnConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["VDN"]


class VDN(ValueDecompositionLearner):
    """VDN on the team reward (eq. 7): ``Q_tot(s, a) = sum_i Q(o_i, a_i)``.

    Sunehag et al., "Value-Decomposition Networks For Cooperative Multi-Agent Learning Based On
    Team Reward", AAMAS 2018; Sutton & Barto (2018), ch. 9-11. Per-UAV networks share their
    parameters (the agent id is in the observation); each UAV acts greedily on its own values,
    which maximizes the sum exactly, so decentralized execution is consistent with the
    centralized target.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator (sizes, device).
        seed: The learner's seed (initialization, exploration and replay sampling).
    """

    name: ClassVar[str] = "vdn"
    label: ClassVar[str] = "VDN"
    config_class: ClassVar[type[BaseModel]] = VdnConfig
    cfg: VdnConfig

    def _mixer(self, sim: NomaSimulator) -> TensorDictModule:
        return TensorDictModule(
            VDNMixer(n_agents=sim.n_uavs, device=self.device),
            in_keys=[("agents", "chosen_action_value")],
            out_keys=["chosen_action_value"],
        )
