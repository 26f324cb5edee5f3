"""Optional TensorBoard event files of a training run (``run.tensorboard``, ``tamarl train
--tensorboard``), written with ``tensorboardX`` beside the CSV files so a run can be watched live
with ``tensorboard --logdir <out>/tensorboard``. Scalars are means over seeds, indexed by env
steps per seed."""

from __future__ import annotations

import math
import os

import numpy as np


class TensorBoardLog:
    """Event files in ``directory``: ``train/<metric>`` per update, ``eval/<metric>`` and
    ``eval_stochastic/<metric>`` per evaluation."""

    def __init__(self, directory: str):
        from tensorboardX import SummaryWriter

        os.makedirs(directory, exist_ok=True)
        self._w = SummaryWriter(directory)

    def updates(self, rows: list[dict]) -> None:
        """Log the metrics.csv rows of one chunk (one row per update and seed)."""
        by_update: dict[int, list[dict]] = {}
        for r in rows:
            by_update.setdefault(r["update"], []).append(r)
        for _, rs in sorted(by_update.items()):
            step = int(rs[0]["env_steps"])
            for k in rs[0]:
                if k in ("update", "seed", "env_steps"):
                    continue
                vals = [r[k] for r in rs if not math.isnan(r[k])]
                if vals:
                    self._w.add_scalar(f"train/{k}", float(np.mean(vals)), step)
        self._w.flush()

    def evaluation(self, env_steps: int, summ: dict) -> None:
        """Log one evaluation summary (lists over seeds)."""
        for k, v in summ.items():
            tag = f"eval_stochastic/{k[len('stochastic_'):]}" if k.startswith("stochastic_") else f"eval/{k}"
            self._w.add_scalar(tag, float(np.mean(v)), int(env_steps))
        self._w.flush()

    def close(self) -> None:
        self._w.close()
