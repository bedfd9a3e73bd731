"""TensorBoard logging through TorchRL's logger, resumable without doubled-back curves."""

from __future__ import annotations

from typing import Any

from torch.utils.tensorboard import SummaryWriter
from torchrl.record.loggers import TensorboardLogger

__all__ = ["RunLogger"]


class RunLogger(TensorboardLogger):
    """TorchRL's ``TensorboardLogger`` writing ``<run_dir>/tb``, purging steps past a resume.

    After a resume from env step ``purge_step``, events the killed run wrote beyond that step
    are hidden by TensorBoard, so each curve continues without overlap.

    Args:
        run_dir: The run folder.
        purge_step: The env step the run resumes from (0 for a new run).
    """

    def __init__(self, run_dir: str, purge_step: int = 0) -> None:
        self._purge_step = purge_step or None
        super().__init__(exp_name="tb", log_dir=run_dir)

    def _create_experiment(self) -> SummaryWriter:
        import os

        return SummaryWriter(
            log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=self._purge_step
        )

    def log_config(self, config: dict[str, Any]) -> None:
        """Log a nested config as TensorBoard hparams and as a markdown table of its keys."""
        flat = _flatten(config)
        self.log_hparams(
            {k: v if isinstance(v, (int, float, str, bool)) else str(v) for k, v in flat.items()}
        )
        rows = "\n".join(f"|{k}|{v}|" for k, v in flat.items())
        self.experiment.add_text("config", f"|key|value|\n|-|-|\n{rows}")

    def log_scalars(self, values: dict[str, float], step: int) -> None:
        """Log several scalars at one step."""
        for name, value in values.items():
            self.log_scalar(name, float(value), step=step)

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Log a matplotlib figure as an image."""
        self.experiment.add_figure(tag, figure, global_step=step, close=True)

    def close(self) -> None:
        """Flush and close the event file."""
        self.experiment.flush()
        self.experiment.close()


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out
