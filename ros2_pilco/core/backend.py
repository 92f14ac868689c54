"""Array-backend selection so every formula is written once.

Core formulas are written against an array namespace ``xp`` that is either
:mod:`numpy` (run-time nodes: controller, plant, monitor, which must not need
JAX) or :mod:`jax.numpy` (the learner, which differentiates through them).
``xp_of`` picks the namespace from the arguments: if any of them is a JAX
array or tracer, JAX is used, otherwise NumPy.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np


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
    """Switch JAX to float64 (the core's gradients are checked in float64)."""
    import jax

    jax.config.update("jax_enable_x64", True)
