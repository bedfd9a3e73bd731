"""Progress that suits where the output goes: a live bar on a terminal, plain lines elsewhere.

On a terminal ``progress_bar`` is tqdm's bar. When the output is a file, a pipe or a CI log,
a bar's carriage returns and colour codes would fill it with redrawn fragments, so it is a
``PlainProgress`` instead: one ordinary line every ``PLAIN_EVERY_S`` seconds and one at the
end, with the count, the share done, the rate and the time left (left out until a rate is
known, never "nan"). Both take the same calls (``update``, ``set_postfix``, ``write``,
``refresh``, ``close``, assigning ``n``), so the training loops and the sweep use either.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from types import TracebackType
from typing import IO, Any

from tqdm import tqdm

__all__ = ["PLAIN_EVERY_S", "PlainProgress", "progress_bar"]

PLAIN_EVERY_S = 30.0
"""Seconds between two lines of a ``PlainProgress`` (a progress bar written to a file)."""


def _size(n: float, unit_scale: bool) -> str:
    """``n`` as tqdm shows it: ``1.28M`` with ``unit_scale`` (from 1000 on), else ``1,280``."""
    if unit_scale and abs(n) >= 1000:
        return tqdm.format_sizeof(n)
    return f"{n:,.0f}" if float(n).is_integer() or abs(n) >= 100 else f"{n:.3g}"


class PlainProgress:
    """Progress as plain lines: ``desc: 1.28M/5.00M steps (26%), 12.3k steps/s, ...``.

    No carriage return and no escape code: every line ends with a newline, so a log file or
    a CI page shows each as written.

    Args:
        total: The count at the end (None: unknown, no share or time left is shown).
        desc: What is counted, at the start of every line.
        unit: The unit of the count (``"step"``).
        initial: The count already done (a resumed run's env steps).
        unit_scale: Show counts as ``1.28M`` rather than ``1,280,000``.
        every_s: Seconds between two lines.
        file: Where the lines go (default: standard error, as tqdm).
        rate: Show the rate and the time left (not for steps of very different lengths).
    """

    def __init__(
        self,
        total: float | None,
        desc: str = "",
        unit: str = "it",
        initial: float = 0,
        unit_scale: bool = False,
        every_s: float = PLAIN_EVERY_S,
        file: IO[str] | None = None,
        rate: bool = True,
    ) -> None:
        self.total, self.desc, self.unit, self.unit_scale = total, desc, unit, unit_scale
        self.rate = rate
        self.n = initial
        self.every_s = every_s
        self.file = file
        self._start_n = initial
        self._start = self._last = time.monotonic()
        self._shown_n: float | None = None
        self._postfix = ""
        self._closed = False

    def __enter__(self) -> PlainProgress:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _stream(self) -> IO[str]:
        return self.file if self.file is not None else sys.stderr

    def update(self, n: float = 1) -> None:
        """Count ``n`` more; write a line when ``every_s`` has passed since the last one."""
        self.n += n
        self.refresh(nolock=False)

    def refresh(self, nolock: bool = False) -> None:
        """Write a line if ``every_s`` has passed since the last one (tqdm's signature)."""
        if time.monotonic() - self._last >= self.every_s:
            self._line()

    def set_postfix(
        self, ordered_dict: Mapping[str, Any] | None = None, refresh: bool = True, **kwargs: Any
    ) -> None:
        """Values shown after the count, as ``key=value`` (tqdm's signature)."""
        items = {**(ordered_dict or {}), **kwargs}
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        """A text shown after the count."""
        self._postfix = s

    def write(self, s: str) -> None:
        """Write a message line."""
        print(s, file=self._stream(), flush=True)

    def close(self) -> None:
        """Write the last line (when the count moved since the previous one)."""
        if not self._closed:
            self._closed = True
            if self.n != self._shown_n:
                self._line()

    def line(self) -> str:
        """The line that describes the progress now."""
        elapsed = time.monotonic() - self._start
        scale = self.unit_scale
        parts = [f"{_size(self.n, scale)}"]
        if self.total:
            parts[0] += f"/{_size(self.total, scale)} {self.unit}s ({self.n / self.total:.0%})"
        else:
            parts[0] += f" {self.unit}s"
        done = self.n - self._start_n
        if self.rate and done > 0 and elapsed > 0:
            rate = done / elapsed
            parts.append(f"{_size(rate, scale)} {self.unit}s/s")
        parts.append(f"{tqdm.format_interval(elapsed)} elapsed")
        if self.rate and done > 0 and elapsed > 0 and self.total and self.n < self.total:
            parts.append(f"{tqdm.format_interval((self.total - self.n) * elapsed / done)} left")
        if self._postfix:
            parts.append(self._postfix)
        head = f"{self.desc}: " if self.desc else ""
        return head + ", ".join(parts)

    def _line(self) -> None:
        self.write(self.line())
        self._shown_n, self._last = self.n, time.monotonic()


def progress_bar(
    total: float | None,
    desc: str = "",
    unit: str = "step",
    initial: float = 0,
    enabled: bool = True,
    unit_scale: bool = True,
    file: IO[str] | None = None,
    every_s: float = PLAIN_EVERY_S,
    rate: bool = True,
) -> tqdm | PlainProgress:
    """A tqdm bar when ``file`` (default standard error) is a terminal, else plain lines.

    Args:
        total: The count at the end.
        desc: The bar's label.
        unit: The unit of the count.
        initial: The count already done.
        enabled: False gives a bar that shows nothing (tqdm's ``disable``).
        unit_scale: Show counts as ``1.28M``.
        file: The stream written to.
        every_s: Seconds between two plain lines.
        rate: Show the rate and the time left in the plain lines.

    Returns:
        An object with tqdm's ``update``, ``set_postfix``, ``set_postfix_str``, ``write``,
        ``refresh``, ``close`` and ``n``.
    """
    stream = file if file is not None else sys.stderr
    try:
        live = stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        live = False
    if live or not enabled:
        return tqdm(
            total=total,
            desc=desc,
            unit=unit,
            initial=initial,
            unit_scale=unit_scale,
            disable=not enabled,
            file=file,
        )
    return PlainProgress(total, desc, unit, initial, unit_scale, every_s, file, rate)
