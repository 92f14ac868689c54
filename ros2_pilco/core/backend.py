"""Array-backend selection so every formula is written once.

Core formulas are written against an array namespace ``xp`` that is either
:mod:`numpy` (run-time nodes: controller, plant, monitor, which must not need
JAX) or :mod:`jax.numpy` (the learner, which differentiates through them).
``xp_of`` picks the namespace from the arguments: if any of them is a JAX
array or tracer, JAX is used, otherwise NumPy.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

CACHE_ENV = "ROS2_PILCO_JAX_CACHE"  # directory of compiled rollouts kept across processes; "off" disables
CACHE_MAX_BYTES = 2 * 1024**3


def is_jax_array(a: Any) -> bool:
    """True for JAX arrays and tracers (without importing JAX)."""
    return type(a).__module__.startswith("jax")


def xp_of(*arrays: Any) -> ModuleType:
    """Return ``jax.numpy`` if any argument is a JAX array/tracer, else ``numpy``."""
    for a in arrays:
        if is_jax_array(a):
            import jax.numpy as jnp

            return jnp
    return np


def enable_jax_x64() -> None:
    """Switch JAX to float64 (the core's gradients are checked in float64) and keep compiled
    functions on disk (:func:`compilation_cache_dir`)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = compilation_cache_dir()
    if cache is not None and jax.config.jax_compilation_cache_dir != str(cache):
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        try:
            import filelock  # noqa: F401 - JAX needs it to enforce the size limit
        except ImportError:
            return
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)


def compilation_cache_dir() -> Path | None:
    """Where JAX keeps compiled rollouts across processes, or None (off).

    Compiling one rollout's value and gradient takes 10-30 s and happens again for every new
    data size, in every process: a restarted learner, each learning run of an experiment, each
    test. Loaded from this cache it takes 1-3 s. ``$ROS2_PILCO_JAX_CACHE`` (a directory, or
    "off") overrides the default ``$XDG_CACHE_HOME/ros2_pilco/jax``; JAX's own
    ``JAX_COMPILATION_CACHE_DIR``, when set, is left alone.
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    value = os.environ.get(CACHE_ENV, "")
    if value.lower() in ("off", "0", "none", "false"):
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ros2_pilco" / "jax"
