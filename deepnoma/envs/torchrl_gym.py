"""The action mask through TorchRL's ``GymEnv`` / ``GymWrapper`` of ``deepnoma/UavNoma-v0``.

TorchRL's Gymnasium wrapper reads observations from the observation space and nothing from
``info`` unless told to, so the mask in ``info["action_mask"]`` is lost. ``mask_gym_actions``
registers an info reader for it (``ActionMaskReader``) and adds TorchRL's ``ActionMask``
transform, so that the action spec (and ``env.rand_action``, random collectors, masked
policies reading ``"action_mask"``) only offer allowed actions::

    from torchrl.envs import GymEnv
    from deepnoma.envs import ENV_ID, mask_gym_actions

    env = mask_gym_actions(GymEnv(ENV_ID, scenario="small_2uav", categorical_action_encoding=True))
    rollout = env.rollout(40)  # random actions, never a masked move
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Categorical, Composite, MultiCategorical, MultiOneHot, OneHot
from torchrl.envs import ActionMask, TransformedEnv
from torchrl.envs.gym_like import BaseInfoDictReader
from torchrl.envs.libs.gym import GymWrapper

from deepnoma.errors import ConfigError

__all__ = ["ActionMaskReader", "mask_gym_actions"]


class ActionMaskReader(BaseInfoDictReader):
    """Reads ``info["action_mask"]`` into ``"action_mask"`` in the bool form TorchRL masks with.

    The Gymnasium face gives the mask in the forms Gymnasium's ``sample(mask=...)`` takes (int8,
    ``[N, A]`` or ``[A^N]``); TorchRL's finite action specs take a bool mask shaped after the
    spec: ``[N, A]`` for a ``Categorical`` of shape ``[N]`` (the multi-discrete action with
    ``categorical_action_encoding=True``), ``[N * A]`` for a ``MultiOneHot`` (the per-UAV masks
    concatenated), ``[A^N]`` for the discrete joint action. The entries are the same, in the
    same order: only the shape differs.

    Args:
        shape: The mask's shape, without batch dimensions.
        key: The tensordict key to write.
    """

    def __init__(self, shape: tuple[int, ...], key: str = "action_mask") -> None:
        self.shape = tuple(int(d) for d in shape)
        self.key = key
        n = self.shape[-1]
        self._spec = Composite({key: Binary(n=n, shape=self.shape, dtype=torch.bool)})

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        """Write the mask of ``info_dict`` into ``tensordict`` (``[*batch, *shape]`` bool)."""
        mask = torch.as_tensor(np.asarray(info_dict["action_mask"]) != 0)
        tensordict.set(self.key, mask.reshape(*tensordict.batch_size, *self.shape))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        """The spec of what the reader writes."""
        return self._spec


def _mask_shape(spec: Any) -> tuple[int, ...]:
    """The mask shape TorchRL's ``update_mask`` takes for a finite action spec (no batch dims)."""
    if isinstance(spec, (OneHot, MultiOneHot)):
        return tuple(spec.shape)
    if isinstance(spec, MultiCategorical):
        return (*spec.shape[:-1], int(spec.nvec.reshape(-1, spec.nvec.shape[-1])[0].sum()))
    if isinstance(spec, Categorical):
        return (*spec.shape, int(spec.space.n))
    raise ConfigError(
        f"mask_gym_actions: the action spec is a {type(spec).__name__}, not a finite one "
        "(OneHot, Categorical, MultiOneHot, MultiCategorical): wrap deepnoma/UavNoma-v0"
    )


def mask_gym_actions(env: GymWrapper) -> TransformedEnv:
    """TorchRL's wrapper of ``deepnoma/UavNoma-v0`` with its action mask read and applied.

    Args:
        env: ``torchrl.envs.GymEnv(ENV_ID, ...)`` or ``GymWrapper(gymnasium.make(ENV_ID, ...))``,
            either joint-action form, one-hot or categorical action encoding.

    Returns:
        ``TransformedEnv(env, ActionMask())`` with ``"action_mask"`` (bool, shaped for the
        action spec, see ``ActionMaskReader``) in every reset and step output, and the action
        spec masked by it.

    Raises:
        ConfigError: If the env's action spec is not finite (not a deepnoma env).
    """
    spec = env.full_action_spec[env.action_key]
    env.set_info_dict_reader(ActionMaskReader(_mask_shape(spec)))
    return TransformedEnv(env, ActionMask())
