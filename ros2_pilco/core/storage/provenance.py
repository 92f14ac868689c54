"""What a run's figures depend on beyond the code: interpreter, numerical packages, processor."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np


def cpu_description(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The processor model and its widest vector extension (from Linux's ``cpuinfo``; else what
    :mod:`platform` says). With the same package versions a seed gave different runs on two
    machines, most likely through the kernels BLAS and XLA pick for the processor (docs/results.md)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return platform.processor() or platform.machine() or "unknown"
    first = text.split("\n\n", 1)[0].splitlines()  # the first processor's block
    fields = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in first if ":" in line)}
    name = " ".join(fields.get("model name", "").split())
    flags = set(fields.get("flags", fields.get("Features", "")).split())
    simd = next((f for f in ("avx512f", "avx2", "avx", "sse4_2", "asimd", "neon") if f in flags), "")
    return ", ".join(v for v in (name or platform.machine(), simd) if v) or "unknown"


def versions() -> dict[str, str]:
    """The interpreter, numerical packages and processor a seeded run's figures depend on."""
    import scipy

    out = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
           "cpu": cpu_description()}
    try:
        import jax

        out["jax"] = jax.__version__
    except ImportError:  # pragma: no cover - jax is an optional extra
        pass
    return out
