"""Training: the loop over TorchRL collector batches, checkpoints and logging."""
