"""Progress of a training run: a ``tqdm`` bar over updates (on a terminal) with env steps/s and
the time left, and log lines that print above the bar instead of breaking it."""

from __future__ import annotations

import sys
from typing import Callable


def fmt_s(seconds: float) -> str:
    """``seconds`` as e.g. "1h02m", "4m05s" or "12s"."""
    s = int(round(seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """Log lines through ``log``; with ``bar`` also a tqdm bar over ``total`` updates (starting at
    ``initial``) on stdout, whose postfix carries env steps/s per seed and the time left. The bar
    is for terminals: in a log file the per-chunk lines carry the same figures."""

    def __init__(self, log: Callable[[str], None], total: int, initial: int = 0, bar: bool = False):
        self._log = log
        self._bar = None
        if bar:
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit="update", file=sys.stdout, dynamic_ncols=True,
                             smoothing=0.3, bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} updates {postfix}")

    def line(self, text: str) -> None:
        """Print one log line (above the bar when there is one)."""
        if self._bar is None:
            self._log(text)
        else:
            with self._bar.external_write_mode():
                self._log(text)

    def advance(self, n: int, steps_per_s: float | None, left_s: float | None) -> None:
        """Move the bar by ``n`` updates and show the measured env steps/s and the time left."""
        if self._bar is None:
            return
        post = []
        if steps_per_s is not None:
            post.append(f"{steps_per_s:,.0f} env steps/s")
        if left_s is not None:
            post.append(f"training left {fmt_s(left_s)}")
        self._bar.set_postfix_str("  ".join(post), refresh=False)
        self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
