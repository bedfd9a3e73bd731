"""Training: the loop over TorchRL collector batches, checkpoints and logging."""

__all__: list[str] = []  # the modules of the package are its public parts
