"""deepnoma: RL trajectory planning for multi-UAV uplink NOMA networks, on TorchRL."""

__version__ = "0.1.0"
