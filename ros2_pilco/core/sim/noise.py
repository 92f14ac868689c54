"""Zero-mean measurement-noise models and piecewise-constant σ schedules (Chapters 6, 7).

Observations are ``y_t = x_t + eps_t`` (Eq. (6-2)). Every model is zero-mean
and scaled by ``sigma`` (a scalar or one value per state, broadcast along the
last axis of a sample); the families match Section 6-1:

* ``gaussian``     N(0, σ²) per state (Eq. (6-3));
* ``skew_normal``  shape α, location/scale chosen so mean 0, variance σ² (Eqs. (6-4)/(6-5));
* ``student_t``    σ · t_ν, variance σ² ν/(ν − 2) for ν > 2 (Eq. (6-7)), infinite for ν ≤ 2;
* ``salt_pepper``  ±a with probability p = σ²/(2a²) each, else 0 (Eqs. (6-9)/(6-10)); a ≥ σ.

``NoiseSchedule`` makes σ a step function of time, as in the A-PILCO
experiments of Section 7-1 (e.g. σ = 0.01 until t = 60 s, then 0.04).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, ClassVar, Optional, Sequence, Union

import numpy as np

SigmaLike = Union[float, Sequence[float], np.ndarray]

_TIME_TOL = 1e-9  # a step at t_c applies from t >= t_c - tol (robust to t0 + k * dt rounding)


def _check_sigma(sigma: Any, what: str = "sigma") -> Union[float, tuple[float, ...]]:
    """σ as a float or tuple of floats; finite and >= 0, else ValueError."""
    a = np.asarray(sigma, dtype=float)
    if a.ndim > 1 or a.size == 0:
        raise ValueError(f"{what} must be a scalar or a 1-D list, got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{what} must be finite and >= 0, got {sigma!r}")
    return float(a) if a.ndim == 0 else tuple(float(v) for v in a)


def _shape(size_or_dim: Union[int, Sequence[int]]) -> tuple[int, ...]:
    if isinstance(size_or_dim, numbers.Integral):
        return (int(size_or_dim),)
    return tuple(int(n) for n in size_or_dim)


@dataclass(frozen=True)
class NoiseModel:
    """Base class: zero-mean noise of scale ``sigma``; subclasses draw unit-scale samples."""

    sigma: SigmaLike
    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma", _check_sigma(self.sigma))

    def _unit(self, rng: np.random.Generator, shape: tuple[int, ...], sigma: np.ndarray) -> np.ndarray:
        """Samples for unit scale (the result is multiplied by σ)."""
        raise NotImplementedError

    @property
    def variance(self) -> Union[float, np.ndarray]:
        """Theoretical variance of one sample (σ² times the unit variance)."""
        return np.asarray(self.sigma) ** 2 * self._unit_variance()

    def _unit_variance(self) -> float:
        return 1.0

    def sample(
        self,
        rng: np.random.Generator,
        size_or_dim: Union[int, Sequence[int]],
        sigma: Optional[SigmaLike] = None,
    ) -> np.ndarray:
        """Draw noise of shape ``size_or_dim`` (an int D or a shape); ``sigma`` overrides σ."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator")
        shape = _shape(size_or_dim)
        sig = np.asarray(self.sigma if sigma is None else _check_sigma(sigma), dtype=float)
        try:
            sig = np.broadcast_to(sig, shape)
        except ValueError:
            raise ValueError(f"sigma of shape {sig.shape} does not broadcast to samples {shape}") from None
        return sig * self._unit(rng, shape, sig)


@dataclass(frozen=True)
class GaussianNoise(NoiseModel):
    """N(0, σ²) independently per state, Eq. (6-3)."""

    kind: ClassVar[str] = "gaussian"

    def _unit(self, rng, shape, sigma):
        return rng.standard_normal(shape)


@dataclass(frozen=True)
class SkewNormalNoise(NoiseModel):
    """Skew-normal with shape α, shifted and scaled to mean 0 and variance σ² (Eqs. (6-4)/(6-5))."""

    alpha: float = 0.0
    kind: ClassVar[str] = "skew_normal"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not np.isfinite(self.alpha):
            raise ValueError(f"skew_normal: alpha must be finite, got {self.alpha}")
        object.__setattr__(self, "alpha", float(self.alpha))

    @property
    def delta(self) -> float:
        return self.alpha / math.sqrt(1.0 + self.alpha**2)  # Eq. (6-5)

    @property
    def skewness(self) -> float:
        """Theoretical skewness (sign of α, magnitude < 0.9953)."""
        m = self.delta * math.sqrt(2.0 / math.pi)
        return (4.0 - math.pi) / 2.0 * m**3 / (1.0 - m**2) ** 1.5

    def _unit(self, rng, shape, sigma):
        d = self.delta
        omega = 1.0 / math.sqrt(1.0 - 2.0 * d**2 / math.pi)  # Eq. (6-4) with σ = 1
        xi = -omega * d * math.sqrt(2.0 / math.pi)  # Eq. (6-4) with μ = 0
        # standard skew-normal: δ|U0| + sqrt(1 - δ²) U1 for independent standard normals
        z = d * np.abs(rng.standard_normal(shape)) + math.sqrt(1.0 - d**2) * rng.standard_normal(shape)
        return xi + omega * z


@dataclass(frozen=True)
class StudentTNoise(NoiseModel):
    """σ · t_ν: heavy tails, ν → ∞ gives N(0, σ²); variance σ² ν/(ν − 2) for ν > 2, else inf."""

    nu: float = math.inf
    kind: ClassVar[str] = "student_t"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (self.nu > 0):  # also rejects NaN; inf is allowed (Gaussian limit)
            raise ValueError(f"student_t: degrees of freedom nu must be > 0, got {self.nu}")
        object.__setattr__(self, "nu", float(self.nu))

    def _unit_variance(self) -> float:
        if math.isinf(self.nu):
            return 1.0
        return self.nu / (self.nu - 2.0) if self.nu > 2 else math.inf  # Eq. (6-7)

    def _unit(self, rng, shape, sigma):
        if math.isinf(self.nu):
            return rng.standard_normal(shape)
        return rng.standard_t(self.nu, shape)


@dataclass(frozen=True)
class SaltPepperNoise(NoiseModel):
    """Values ±a with probability p = σ²/(2a²) each and 0 otherwise (Eqs. (6-9)/(6-10)).

    ``a`` is a scalar or one location per state; requires a ≥ σ (so p ≤ 1/2).
    """

    a: SigmaLike = 1.0
    kind: ClassVar[str] = "salt_pepper"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "a", _check_sigma(self.a, "salt_pepper: location a"))
        self._check_locations(np.asarray(self.sigma))

    def _check_locations(self, sigma: np.ndarray) -> None:
        a = np.asarray(self.a)
        try:
            a, sigma = np.broadcast_arrays(a, sigma)
        except ValueError:
            raise ValueError(f"salt_pepper: a {a.shape} and sigma {sigma.shape} do not broadcast") from None
        if np.any(a <= 0) or np.any(a < sigma):
            raise ValueError(
                f"salt_pepper: location a = {self.a} must be > 0 and >= sigma = {sigma.tolist()}"
            )

    def _unit(self, rng, shape, sigma):
        self._check_locations(sigma)
        a = np.broadcast_to(np.asarray(self.a, dtype=float), shape)
        p = sigma**2 / (2.0 * a**2)  # Eq. (6-10)
        r = rng.random(shape)
        # unit-scale sample so that σ * sample takes the values ±a (0 where σ = 0: p = 0)
        scale = np.divide(a, sigma, out=np.zeros(shape), where=sigma > 0)
        return scale * ((r < p).astype(float) - ((r >= p) & (r < 2 * p)).astype(float))

    @property
    def p(self) -> Union[float, np.ndarray]:
        """Probability of each of the two locations ±a."""
        return np.asarray(self.sigma) ** 2 / (2.0 * np.asarray(self.a) ** 2)


NOISE_KINDS: dict[str, type[NoiseModel]] = {
    cls.kind: cls for cls in (GaussianNoise, SkewNormalNoise, StudentTNoise, SaltPepperNoise)
}
_REQUIRED = {"skew_normal": {"alpha"}, "student_t": {"nu"}, "salt_pepper": {"a"}}


def make_noise(kind: str, sigma: SigmaLike, **params: Any) -> NoiseModel:
    """Build a noise model by kind (see ``NOISE_KINDS``); bad kinds/params raise ValueError."""
    if kind not in NOISE_KINDS:
        raise ValueError(f"unknown noise kind {kind!r}; known kinds: {sorted(NOISE_KINDS)}")
    cls = NOISE_KINDS[kind]
    allowed = {f.name for f in dataclasses.fields(cls) if f.name != "sigma"}
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError(f"unknown parameters {unknown} for noise {kind!r}; allowed: {sorted(allowed)}")
    missing = sorted(_REQUIRED.get(kind, set()) - set(params))
    if missing:
        raise ValueError(f"noise {kind!r} needs parameters {missing}")
    return cls(sigma, **params)


@dataclass(frozen=True)
class NoiseSchedule:
    """Piecewise-constant σ(t): ``sigmas[i]`` holds from ``times[i]`` until ``times[i + 1]``.

    The first σ also holds for every t before ``times[1]`` (``times[0]`` may be -inf).
    σ values are scalars (the same σ for all states).
    """

    times: tuple[float, ...]
    sigmas: tuple[float, ...]

    def __post_init__(self) -> None:
        t = tuple(float(v) for v in self.times)
        s = tuple(float(v) for v in self.sigmas)
        if len(t) == 0 or len(t) != len(s):
            raise ValueError(
                f"schedule needs equally many (>= 1) times and sigmas, got {len(t)} and {len(s)}"
            )
        if any(math.isnan(v) or v == math.inf for v in t) or any(b <= a for a, b in zip(t, t[1:])):
            raise ValueError(f"schedule times must be strictly increasing and finite, got {t}")
        if any(not math.isfinite(v) or v < 0 for v in s):
            raise ValueError(f"schedule sigmas must be finite and >= 0, got {s}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "sigmas", s)

    @classmethod
    def constant(cls, sigma: float) -> "NoiseSchedule":
        return cls((-math.inf,), (sigma,))

    @classmethod
    def parse(cls, spec: Any) -> "NoiseSchedule":
        """From "0.01,60:0.04" (σ0, then t:σ changes), a number, or a YAML-style list.

        List items: a number (first item only), "t:σ" strings, [t, σ] pairs, or
        mappings {t|time: ..., sigma: ...}.
        """
        if isinstance(spec, NoiseSchedule):
            return spec
        if isinstance(spec, numbers.Real) and not isinstance(spec, bool):
            return cls.constant(float(spec))
        if isinstance(spec, str):
            items: list[Any] = [p.strip() for p in spec.split(",")]
            if any(p == "" for p in items):
                raise ValueError(f"empty entry in noise schedule {spec!r}")
        elif isinstance(spec, (list, tuple)):
            items = list(spec)
        else:
            raise ValueError(f"cannot parse a noise schedule from {spec!r}")
        if not items:
            raise ValueError("empty noise schedule")
        times, sigmas = [], []
        for i, item in enumerate(items):
            t, s = cls._parse_item(item, first=(i == 0))
            times.append(t)
            sigmas.append(s)
        return cls(tuple(times), tuple(sigmas))

    @staticmethod
    def _parse_item(item: Any, first: bool) -> tuple[float, float]:
        try:
            if isinstance(item, str):
                if ":" in item:
                    t, s = item.split(":")
                    return float(t), float(s)
                if first:
                    return -math.inf, float(item)
            elif isinstance(item, dict):
                unknown = set(item) - {"t", "time", "sigma"}
                if unknown or "sigma" not in item:
                    raise ValueError
                t = item.get("t", item.get("time", -math.inf if first else None))
                return float(t), float(item["sigma"])
            elif isinstance(item, (list, tuple)) and len(item) == 2:
                return float(item[0]), float(item[1])
            elif isinstance(item, numbers.Real) and first:
                return -math.inf, float(item)
        except (TypeError, ValueError):
            pass
        raise ValueError(f"bad noise-schedule entry {item!r} (want 't:sigma', [t, sigma] or {{t:, sigma:}})")

    def sigma_at(self, t: Union[float, np.ndarray]) -> Union[float, np.ndarray]:
        """σ at time(s) t; a change at t_c applies from t_c on (with a 1e-9 s tolerance)."""
        ta = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(ta)):
            raise ValueError(f"time must be finite, got {t}")
        i = np.searchsorted(np.asarray(self.times), ta + _TIME_TOL, side="right") - 1
        out = np.asarray(self.sigmas)[np.clip(i, 0, None)]
        return float(out) if out.ndim == 0 else out

    def to_spec(self) -> str:
        """Inverse of :meth:`parse` for strings, e.g. "0.01,60:0.04"."""
        parts = [f"{t!r}:{s!r}" for t, s in zip(self.times, self.sigmas)]
        if self.times[0] == -math.inf:
            parts[0] = repr(self.sigmas[0])
        return ",".join(parts)
