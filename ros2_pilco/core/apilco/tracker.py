"""A-PILCO variance tracker and relearn decision (thesis chapter 7, appendix B-2).

NumPy/SciPy only: this runs inside the monitor node, which must never import JAX.

The monitor feeds one residual per control step, eps_t = y_t - yhat_t (Eq. 7-3), where yhat_t
is the one-step GP prediction (Eqs. 7-1, 7-2) computed elsewhere. Over a sliding window of the
last N residuals the tracker forms, per state, the statistic
chi2 = (N-1) * var / sigma_pi^2 (Eq. 7-4), with the noise variance sigma_pi^2 that the CURRENT
GP controller was learned for (Eq. 3-49), and tests it against the two-sided chi-squared bounds
for N-1 degrees of freedom. With ddof=1 and iid N(0, sigma_pi^2) residuals, chi2 ~ chi2_{N-1}
exactly, so each state leaves its bounds with probability 1 - confidence.

Decision (appendix B-2, lines 97-104): the reference relearns when ALL decision states are
above the upper bound, or ALL are below the lower bound, on the same sample. The rules here
count the out-of-bounds states on each side separately ("all": every decision state, "any":
one, "k_of_n": k of them); a side must reach the required count for ``consecutive`` samples.

Cart-pole state convention: [x, x_dot, theta_dot, theta]. The thesis weights
w = [1/3, 1/3, 0, 1/3] and decision states [1 2 4] (1-based) exclude the pole's angular
velocity (0-based index 2), whose residual carries a model-error offset (section 7-2).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import stats

from ros2_pilco.core.config.strict import check

logger = logging.getLogger(__name__)

Rule = Literal["all", "any", "k_of_n"]


@functools.lru_cache(maxsize=256)
def chi2_bounds(dof: int, confidence: float) -> tuple[float, float]:
    """Two-sided ``confidence`` interval (lower, upper) of the chi-squared distribution.

    lower = ppf((1-c)/2), upper = ppf(1-(1-c)/2) (computed as isf((1-c)/2) for accuracy).
    Table A-1 lists UPPER-tail probabilities P(chi2 > x) = p, so the 99 % interval used by the
    thesis is (column 0.995, column 0.005), e.g. (13.121, 52.336) for 29 dof, and the 95 %
    interval is (column 0.975, column 0.025).
    """
    if isinstance(dof, bool) or int(dof) != dof or dof < 1:
        raise ValueError(f"dof must be an integer >= 1, got {dof!r}")
    if not (np.isfinite(confidence) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    alpha = (1.0 - confidence) / 2.0
    return float(stats.chi2.ppf(alpha, int(dof))), float(stats.chi2.isf(alpha, int(dof)))


def _normalised_weights(weights: Any) -> np.ndarray:
    """w of Eq. (7-5) scaled to sum 1 (it is a weighted mean)."""
    w = np.asarray(weights, dtype=float)
    check(w.ndim == 1 and w.size > 0, "weights", f"must be a non-empty list, got shape {w.shape}")
    check(bool(np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0), "weights",
          f"must be >= 0 with a positive sum, got {w.tolist()}")
    return w / w.sum()


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Settings of the tracker, validated here and only here (a bad one raises
    :class:`~ros2_pilco.core.config.strict.Invalid` naming it); D is ``len(weights)``.

    window: N residuals per variance estimate (thesis: 30). confidence: two-sided chi2
    interval (0.99). weights: w of Eq. (7-5), zero on excluded states, scaled to sum 1.
    decision_states: indices used by the rule (None: all not excluded). excluded_states:
    states left out of decision and sigma estimate ((2,) = theta_dot for the cart-pole).
    rule/k: "all", "any" or "k_of_n" (k states). consecutive: M samples the rule must hold.
    """

    window: int = 30
    confidence: float = 0.99
    weights: tuple[float, ...] = (1 / 3, 1 / 3, 0.0, 1 / 3)
    decision_states: tuple[int, ...] | None = None
    excluded_states: tuple[int, ...] = (2,)
    rule: Rule = "all"
    k: int | None = None
    consecutive: int = 1

    def __post_init__(self) -> None:
        """Validates and normalises every setting; a bad one raises ``Invalid`` naming it."""
        set_ = functools.partial(object.__setattr__, self)
        check(not isinstance(self.window, bool) and int(self.window) == self.window and self.window >= 2, "window",
              f"must be >= 2 (an integer: chi^2 has N-1 degrees of freedom), got {self.window!r}")
        check(bool(np.isfinite(self.confidence)) and 0 < self.confidence < 1, "confidence",
              f"must be in (0, 1), got {self.confidence!r}")
        w = _normalised_weights(self.weights)
        dim = w.size
        excluded = _indices(self.excluded_states, dim, "excluded_states")
        for i in excluded:
            check(w[i] == 0.0, "excluded_states", f"entry {i} must index a state with weight 0")
        if self.decision_states is None:
            decision = tuple(i for i in range(dim) if i not in excluded)
        else:
            decision = _indices(self.decision_states, dim, "decision_states")
            check(not set(decision) & set(excluded), "decision_states", f"{decision} overlap excluded_states")
        check(bool(decision), "excluded_states", "must leave at least one decision state")
        check(self.rule in ("all", "any", "k_of_n"), "decision", f"must be all, any or k_of_n, got {self.rule!r}")
        if self.rule == "k_of_n":
            check(self.k is not None and not isinstance(self.k, bool) and int(self.k) == self.k
                  and 1 <= self.k <= len(decision), "k", f"must be an integer in [1, {len(decision)}] for k_of_n")
        else:
            check(self.k is None, "k", "is only used with decision k_of_n")
        c = self.consecutive
        check(not isinstance(c, bool) and int(c) == c and c >= 1, "consecutive", f"must be an integer >= 1, got {c!r}")
        set_("window", int(self.window))
        set_("confidence", float(self.confidence))
        set_("weights", tuple(float(v) for v in w))
        set_("excluded_states", excluded)
        set_("decision_states", decision)
        set_("k", None if self.k is None else int(self.k))
        set_("consecutive", int(c))

    @property
    def dim(self) -> int:
        """State dimension D."""
        return len(self.weights)

    @property
    def required_count(self) -> int:
        """Number of decision states that must be out of bounds on one side."""
        n = len(self.decision_states or ())
        return {"all": n, "any": 1}.get(self.rule, self.k or n)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrackerConfig:
        """Build from a (YAML) mapping; lists become tuples, unknown keys raise."""
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown tracker settings: {sorted(unknown)}")
        conv = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**conv)


def _indices(idx: Sequence[int], dim: int, name: str) -> tuple[int, ...]:
    out = tuple(int(i) for i in idx)
    check(all(0 <= i < dim for i in out) and len(set(out)) == len(out), name,
          f"must be distinct state indices in [0, {dim}), got {tuple(idx)}")
    return tuple(sorted(out))


@dataclasses.dataclass(frozen=True)
class TrackerStatus:
    """Tracker output after one sample; arrays are [D] (NaN while fewer than 2 residuals).

    During warm-up (ready False) the statistic uses the m < N residuals held, with m-1 dof
    and matching bounds; no decision is made then. direction: +1 above upper, -1 below lower.
    """

    sample_count: int  # residuals accepted since the last reset
    rejected_count: int  # non-finite residuals dropped since the last reset
    ready: bool  # window full (sample_count >= N): decisions are valid
    dof: int  # degrees of freedom of chi2 (N-1 once ready)
    variance: np.ndarray  # [D] window sample variance, ddof=1
    chi2: np.ndarray  # [D] Eq. (7-4)
    lower: float
    upper: float
    out_of_bounds: np.ndarray  # [D] bool
    direction: np.ndarray  # [D] int: +1 above, -1 below, 0 inside
    sigma_hat: float  # sqrt(w . variance), Eq. (7-5)
    triggered: bool
    consecutive_count: int  # ready samples in a row on which the rule held

    def to_dict(self) -> dict[str, Any]:
        """Plain Python types (lists, floats, bools) for messages and logs."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def _rule_holds(direction: np.ndarray, config: TrackerConfig) -> np.ndarray:
    """direction: [..., D] -> [...] bool, one side reaches ``required_count``."""
    sel = direction[..., list(config.decision_states or ())]
    need = config.required_count
    return (np.sum(sel > 0, axis=-1) >= need) | (np.sum(sel < 0, axis=-1) >= need)


def positive_per_state(sigma: Any, dim: int, name: str = "sigma_pi") -> np.ndarray:
    """A positive finite scalar (broadcast) or [dim] vector of standard deviations."""
    s = np.asarray(sigma, dtype=float)
    if s.ndim == 0:
        s = np.full(dim, float(s))
    if s.shape != (dim,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"{name} must be a positive finite scalar or [{dim}], got {sigma!r}")
    return s


class VarianceTracker:
    """Streaming chi-squared variance tracker over the last N residuals (Eqs. 7-3 - 7-5)."""

    def __init__(self, config: TrackerConfig, sigma_pi: float | Sequence[float]) -> None:
        self._config = config
        self._buf = np.zeros((config.window, config.dim))
        self.reset(sigma_pi)

    @property
    def config(self) -> TrackerConfig:
        return self._config

    @property
    def sigma_pi(self) -> np.ndarray:
        """[D] noise std of the current controller (denominator of Eq. 7-4)."""
        return self._sigma_pi.copy()

    @property
    def status(self) -> TrackerStatus:
        return self._status

    def reset(self, sigma_pi: float | Sequence[float] | None = None) -> None:
        """Empty the window (after a relearn), optionally with the new controller's sigma_pi."""
        if sigma_pi is not None:
            self._sigma_pi = positive_per_state(sigma_pi, self._config.dim)
        self._n = 0
        self._rejected = 0
        self._consec = 0
        dim = self._config.dim
        self._status = TrackerStatus(
            sample_count=0, rejected_count=0, ready=False, dof=0,
            variance=np.full(dim, np.nan), chi2=np.full(dim, np.nan), lower=np.nan,
            upper=np.nan, out_of_bounds=np.zeros(dim, dtype=bool),
            direction=np.zeros(dim, dtype=int), sigma_hat=np.nan, triggered=False,
            consecutive_count=0,
        )

    def update(self, residual: Sequence[float]) -> TrackerStatus:
        """Add one residual eps_t = y_t - yhat_t [D]; a non-finite one is counted and dropped."""
        cfg = self._config
        r = np.asarray(residual, dtype=float)
        if r.shape != (cfg.dim,):
            raise ValueError(f"residual must have shape ({cfg.dim},), got {r.shape}")
        if not np.all(np.isfinite(r)):
            self._rejected += 1
            level = logging.WARNING if self._rejected in (1, 10) or self._rejected % 100 == 0 \
                else logging.DEBUG  # throttled: a stuck NaN stream must not flood the log
            logger.log(level, "non-finite residual rejected (%d so far): %s", self._rejected, r)
            self._status = dataclasses.replace(self._status, rejected_count=self._rejected)
            return self._status
        self._buf[self._n % cfg.window] = r
        self._n += 1
        m = min(self._n, cfg.window)
        if m < 2:
            self._status = dataclasses.replace(self._status, sample_count=self._n)
            return self._status
        var = np.var(self._buf[:m], axis=0, ddof=1)
        chi2 = (m - 1) * var / self._sigma_pi**2  # Eq. (7-4)
        lo, hi = chi2_bounds(m - 1, cfg.confidence)
        direction = (chi2 > hi).astype(int) - (chi2 < lo).astype(int)
        ready = self._n >= cfg.window
        holds = ready and bool(_rule_holds(direction, cfg))
        self._consec = self._consec + 1 if holds else 0
        self._status = TrackerStatus(
            sample_count=self._n,
            rejected_count=self._rejected,
            ready=ready,
            dof=m - 1,
            variance=var,
            chi2=chi2,
            lower=lo,
            upper=hi,
            out_of_bounds=direction != 0,
            direction=direction,
            sigma_hat=float(np.sqrt(np.dot(cfg.weights, var))),  # Eq. (7-5)
            triggered=self._consec >= cfg.consecutive,
            consecutive_count=self._consec,
        )
        return self._status


def estimate_sigma(residuals: Any, weights: Sequence[float]) -> float:
    """Noise std from a whole zero-input trial, Eq. (7-5): sqrt(w . var[eps]).

    residuals: [T, D], all samples (not windowed), mean removed per state (ddof=1, so the
    weighted variance is unbiased). weights: [D], scaled to sum 1 (thesis: [1/3, 1/3, 0, 1/3]).
    """
    w = _normalised_weights(weights)
    r = np.asarray(residuals, dtype=float)
    if r.ndim != 2 or r.shape[1] != w.size or r.shape[0] < 2:
        raise ValueError(f"residuals must be [T >= 2, {w.size}], got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("residuals contain NaN or inf")
    return float(np.sqrt(w @ np.var(r, axis=0, ddof=1)))


def noise_changed(sigma_hat: float, sigma_pi: float, tolerance: float) -> bool:
    """Whether the variance trial's σ̂ (Eq. 7-5) differs from σ_ε,π, the noise the policy at
    hand was learned for, by more than ``tolerance`` (relative).

    The χ² rule also fires when model error, not noise, puts the residuals out of bounds (a
    policy operating where the model has little data; cf. the biased θ̇ of Figure 7-2a). The
    variance trial measures the noise itself, so a σ̂ within the tolerance marks a false
    alarm: relearning would only repeat the old session. Unknown σ_ε,π (<= 0): changed.
    """
    if not (sigma_pi > 0 and np.isfinite(sigma_hat)):
        return True
    return bool(abs(float(sigma_hat) / float(sigma_pi) - 1.0) > float(tolerance))


@dataclasses.dataclass(frozen=True)
class TrackHistory:
    """``track`` output over T samples; a rejected row repeats the previous status."""

    accepted: np.ndarray  # [T] bool
    ready: np.ndarray  # [T] bool
    variance: np.ndarray  # [T, D]
    chi2: np.ndarray  # [T, D]
    lower: np.ndarray  # [T]
    upper: np.ndarray  # [T]
    out_of_bounds: np.ndarray  # [T, D] bool
    direction: np.ndarray  # [T, D] int
    sigma_hat: np.ndarray  # [T]
    triggered: np.ndarray  # [T] bool
    consecutive_count: np.ndarray  # [T] int


def track(residuals: Any, config: TrackerConfig, sigma_pi: float | Sequence[float],
          chunk: int = 20000) -> TrackHistory:
    """Vectorised offline equivalent of feeding ``residuals`` [T, D] to a fresh tracker."""
    r = np.asarray(residuals, dtype=float)
    dim, n_win = config.dim, config.window
    if r.ndim != 2 or r.shape[1] != dim:
        raise ValueError(f"residuals must be [T, {dim}], got shape {r.shape}")
    s2 = positive_per_state(sigma_pi, dim) ** 2
    accepted = np.all(np.isfinite(r), axis=1)
    a = r[accepted]
    n_a = a.shape[0]
    var = np.full((n_a, dim), np.nan)
    m = np.minimum(np.arange(1, n_a + 1), n_win)  # [n_a] residuals in the window
    for j in range(1, min(n_win - 1, n_a)):  # warm-up: growing window
        var[j] = np.var(a[: j + 1], axis=0, ddof=1)
    for start in range(n_win - 1, n_a, chunk):  # full windows, chunked to bound memory
        stop = min(start + chunk, n_a)
        win = sliding_window_view(a[start - n_win + 1 : stop], n_win, axis=0)  # [c, D, N]
        var[start:stop] = np.var(win, axis=-1, ddof=1)
    chi2 = (m - 1)[:, None] * var / s2  # Eq. (7-4)
    bounds = np.array([chi2_bounds(int(k), config.confidence) if k >= 1 else (np.nan, np.nan)
                       for k in range(n_win)])  # [N, 2] indexed by dof
    lo, hi = bounds[m - 1, 0], bounds[m - 1, 1]
    with np.errstate(invalid="ignore"):
        direction = (chi2 > hi[:, None]).astype(int) - (chi2 < lo[:, None]).astype(int)
    ready = np.arange(1, n_a + 1) >= n_win
    holds = ready & _rule_holds(direction, config)
    idx = np.arange(n_a)
    last_fail = np.maximum.accumulate(np.where(holds, -1, idx)) if n_a else idx
    consec = idx - last_fail  # length of the current run of ``holds``
    sigma_hat = np.sqrt(var @ np.asarray(config.weights))  # Eq. (7-5)

    # Map accepted-sample results back to time; index -1 -> "no sample yet" row.
    pos = np.cumsum(accepted) - 1

    def at_time(x: np.ndarray, fill: Any) -> np.ndarray:
        padded = np.concatenate([np.full((1,) + x.shape[1:], fill, dtype=x.dtype), x])
        return padded[pos + 1]

    return TrackHistory(
        accepted=accepted,
        ready=at_time(ready, False),
        variance=at_time(var, np.nan),
        chi2=at_time(chi2, np.nan),
        lower=at_time(lo, np.nan),
        upper=at_time(hi, np.nan),
        out_of_bounds=at_time(direction != 0, False),
        direction=at_time(direction, 0),
        sigma_hat=at_time(sigma_hat, np.nan),
        triggered=at_time(consec >= config.consecutive, False),
        consecutive_count=at_time(consec, 0),
    )


def false_trigger_rate(config: TrackerConfig, sigma: float | Sequence[float], n_samples: int,
                       rng: np.random.Generator,
                       sigma_pi: float | Sequence[float] | None = None) -> float:
    """Fraction of ready samples that trigger on iid N(0, sigma^2) residuals [n_samples, D].

    sigma_pi defaults to sigma (the controller matches the constant noise), so every trigger
    is a false one. Overlapping windows make successive samples correlated.
    """
    s = positive_per_state(sigma, config.dim, "sigma")
    if int(n_samples) != n_samples or n_samples <= config.window:
        raise ValueError(f"n_samples must be an integer > window {config.window}")
    res = rng.standard_normal((int(n_samples), config.dim)) * s
    hist = track(res, config, s if sigma_pi is None else sigma_pi)
    return float(np.mean(hist.triggered[hist.ready]))
