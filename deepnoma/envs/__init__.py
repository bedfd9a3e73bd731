"""The NOMA grid world: one batched simulator with TorchRL, Gymnasium and PettingZoo faces.

Importing this package registers the Gymnasium id ``deepnoma/UavNoma-v0``: ``gymnasium.make``
gives ``UavNomaGymEnv`` and ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``
the batched ``UavNomaVectorEnv``. Without importing it first, name the module in the id:
``gymnasium.make("deepnoma.envs:deepnoma/UavNoma-v0")`` (Gymnasium 1.x has no plugin entry
points; this is its way to register an env on demand).
"""

import gymnasium

from deepnoma.actions import (
    ActionError,
    check_actions,
    check_joint_actions,
    joint_action_mask,
    joint_actions,
    split_joint_actions,
)
from deepnoma.envs.gym_env import ENTRY_POINT, ENV_ID, VECTOR_ENTRY_POINT, UavNomaGymEnv
from deepnoma.envs.pettingzoo_env import UavNomaParallelEnv
from deepnoma.envs.replay import draw_user_sequence
from deepnoma.envs.simulator import NomaSimulator, SlotOutcome
from deepnoma.envs.torchrl_env import UavNomaEnv
from deepnoma.envs.torchrl_gym import ActionMaskReader, mask_gym_actions
from deepnoma.envs.vector_env import UavNomaVectorEnv

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT)

__all__ = [
    "ENV_ID",
    "ActionError",
    "ActionMaskReader",
    "NomaSimulator",
    "SlotOutcome",
    "UavNomaEnv",
    "UavNomaGymEnv",
    "UavNomaParallelEnv",
    "UavNomaVectorEnv",
    "check_actions",
    "check_joint_actions",
    "draw_user_sequence",
    "joint_action_mask",
    "joint_actions",
    "mask_gym_actions",
    "split_joint_actions",
]
