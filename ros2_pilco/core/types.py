"""Shared type names and the one moment contract every block follows.

A *Gaussian block* maps an input Gaussian ``x ~ N(m, s)`` (``m``: [D],
``s``: [D, D]) to the moment-matched output ``N(M, S)`` (``M``: [E],
``S``: [E, E]) plus ``C``: [D, E] with ``cov[x, y] = s @ C``
(i.e. ``C = inv(s) cov[x, y]``, computed without inverting ``s``).
This is the contract of the MATLAB PILCO toolbox (gp0, congp, gSat, gTrig),
kept so blocks compose and are all tested the same way.
"""

from __future__ import annotations

from typing import Any, NamedTuple

Array = Any  # numpy.ndarray or jax.Array; shapes are documented per function


class Moments(NamedTuple):
    """Moment-matched output of a Gaussian block."""

    mean: Array  # [E]
    cov: Array  # [E, E]
    io: Array  # [D, E]; cov[input, output] = s @ io
