"""Hydra's settings for ``train.py -m`` (a package, so Hydra finds it as ``pkg://``)."""
