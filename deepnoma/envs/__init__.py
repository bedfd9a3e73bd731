"""The NOMA grid world: one batched simulator with TorchRL, Gymnasium and PettingZoo faces."""

from deepnoma.envs.simulator import NomaSimulator, SlotOutcome, draw_user_sequence
from deepnoma.envs.torchrl_env import UavNomaEnv

__all__ = ["NomaSimulator", "SlotOutcome", "UavNomaEnv", "draw_user_sequence"]
