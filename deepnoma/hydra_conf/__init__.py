"""Hydra's settings for ``train.py -m`` (a package, so Hydra finds it as ``pkg://``)."""

__all__: list[str] = []  # the modules of the package are its public parts
