"""The NOMA grid world: one batched simulator with TorchRL, Gymnasium and PettingZoo faces.

Importing this package registers the Gymnasium id ``deepnoma/UavNoma-v0`` (``UavNomaGymEnv``).
"""

import gymnasium

from deepnoma.envs.gym_env import ENV_ID, UavNomaGymEnv
from deepnoma.envs.pettingzoo_env import UavNomaParallelEnv
from deepnoma.envs.simulator import NomaSimulator, SlotOutcome, draw_user_sequence
from deepnoma.envs.torchrl_env import UavNomaEnv

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id="deepnoma/UavNoma-v0", entry_point="deepnoma.envs.gym_env:UavNomaGymEnv")

__all__ = [
    "ENV_ID",
    "NomaSimulator",
    "SlotOutcome",
    "UavNomaEnv",
    "UavNomaGymEnv",
    "UavNomaParallelEnv",
    "draw_user_sequence",
]
