"""brax's ``Env``, ``State`` and ``Wrapper`` (the environment API this package implements),
imported without the two lines mujoco-mjx prints to stdout on import when its optional NVIDIA
Warp backend is not installed ("Failed to import warp: ...", "Failed to import mujoco_warp:
..."); this package never uses Warp. Anything else printed during the import is passed on, also
when the import fails."""

from __future__ import annotations

import contextlib
import io

_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_quietly():
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from brax.envs import base
    finally:
        rest = [line for line in buf.getvalue().splitlines() if not line.startswith(_NOTICES)]
        if rest:
            print("\n".join(rest))
    return base


_base = _import_quietly()
Env, State, Wrapper = _base.Env, _base.State, _base.Wrapper

__all__ = ["Env", "State", "Wrapper"]
