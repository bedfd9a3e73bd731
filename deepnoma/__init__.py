"""deepnoma: RL trajectory planning for multi-UAV uplink NOMA networks, on TorchRL."""

__all__ = ["__version__"]

__version__ = "0.1.0"
"""deepnoma's version, its one place (``pyproject.toml`` reads it; ``train.py --version``)."""
