"""A scenario made of parts: user models and channel models, each registered by name.

``scenario.users.model`` picks a user model (``static``, the paper's default; ``moving``;
``time_varying``; or any registered with ``register_user_model``) and ``scenario.channel.model``
a channel model (``free_space``, the paper's default; ``los``; or any registered with
``register_channel_model``). The simulator (``deepnoma.envs.NomaSimulator``) composes them; every
gain, association, rate and reward is still computed by ``deepnoma.physics``.
"""

from deepnoma.scenario.base import StaticPart, UserModelBase, UserPart, presence_thresholds
from deepnoma.scenario.channels import ChannelModel, ChannelParams, FreeSpaceChannel, LosChannel
from deepnoma.scenario.registry import (
    CHANNEL_MODELS,
    USER_MODELS,
    Registry,
    register_channel_model,
    register_user_model,
    unregister_channel_model,
    unregister_user_model,
)
from deepnoma.scenario.users import (
    Cluster,
    MovingPart,
    MovingUsers,
    TimeVaryingPart,
    TimeVaryingUsers,
    UserModel,
)

__all__ = [
    "CHANNEL_MODELS",
    "USER_MODELS",
    "ChannelModel",
    "ChannelParams",
    "Cluster",
    "FreeSpaceChannel",
    "LosChannel",
    "MovingPart",
    "MovingUsers",
    "Registry",
    "StaticPart",
    "TimeVaryingPart",
    "TimeVaryingUsers",
    "UserModel",
    "UserModelBase",
    "UserPart",
    "presence_thresholds",
    "register_channel_model",
    "register_user_model",
    "unregister_channel_model",
    "unregister_user_model",
]
