"""Shared helpers for the benchmarks: hardware description, timing, result files."""

from __future__ import annotations

import json
import os
import platform
import time
from typing import Callable

import jax


def hardware() -> dict:
    """The device and software the figures were measured on."""
    dev = jax.devices()[0]
    info = {
        "backend": jax.default_backend(),
        "device": getattr(dev, "device_kind", str(dev)),
        "n_devices": jax.device_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
    }
    return info


def time_compiled(fn: Callable, *args, repeats: int = 5, min_seconds: float = 0.2) -> tuple[float, float]:
    """(compile seconds, median seconds per call) of a jitted ``fn`` on ``args``."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    times = []
    start = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_seconds:
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t)
        if len(times) >= 200:
            break
    times.sort()
    return compile_s, times[len(times) // 2]


def write_json(path: str | None, payload: dict) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(payload, f, indent=2)
        print(f"wrote {path}")


def csv_ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]
