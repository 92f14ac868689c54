"""Trials, events and series derived from the status topics, for recordings and the live view alike.

``learner/status`` (ros2_pilco_msgs/LearnerStatus) carries the session, the phase and the
costs of the session's trials so far; ``monitor/status`` (TrackerStatus) one chi-squared
update per sample. From their sequence:

* a trial ended when ``trial_costs`` grew; its kind is the ``<kind>_trial`` phase it ran in,
  its predicted cost the policy search's result in ``message`` ("predicted cost X"), and it
  solved the task when ``solved`` turned true with it;
* events: ``trigger`` (the monitor's decision rule fired), ``relearn_start`` (a new learning
  session after the first), ``variance_trial`` (a zero-input trial began), ``handover`` (the
  learner hands operation to the controller: phase ``operating``), ``solved``, ``error``.

Inputs are plain dicts (field name -> value) so that decoded recordings, live rclpy messages
and tests all use the same rules.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

_PREDICTED = re.compile(r"predicted cost (-?(?:\d+\.?\d*(?:e[-+]?\d+)?|nan|inf))", re.I)


def _is_message(v: Any) -> bool:
    return hasattr(v, "get_fields_and_field_types") or isinstance(v, SimpleNamespace)


def fields(msg: Any) -> dict[str, Any]:
    """A ROS message (rclpy, or decoded by mcap-ros2-support) as a dict of plain values: arrays as
    lists, nested messages as dicts."""
    names = list(msg.get_fields_and_field_types()) if hasattr(msg, "get_fields_and_field_types") else \
        list(getattr(msg, "__slots__", ()) or vars(msg))
    out = {}
    for n in names:
        v = getattr(msg, n)
        if _is_message(v):
            v = fields(v)
        elif isinstance(v, (list, tuple)) or type(v).__name__ in ("array", "ndarray"):
            v = [fields(x) if _is_message(x) else (x.item() if hasattr(x, "item") else x) for x in v]
        out[n] = v
    return out


def stamp_seconds(st: dict[str, Any]) -> float:
    s = st.get("header", {}).get("stamp", {})
    return float(s.get("sec", 0)) + 1e-9 * float(s.get("nanosec", 0))


def predicted_cost(message: str) -> float | None:
    m = _PREDICTED.search(message or "")
    if not m:
        return None
    v = float(m.group(1))
    return v if math.isfinite(v) else None


@dataclass
class LearnerTrack:
    """Follows ``learner/status``: trial records (as ``learn`` writes them) and events."""

    trials: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    last: dict[str, Any] = field(default_factory=dict)
    _session: int | None = None
    _ncosts: int = 0
    _kind: str | None = None
    _predicted: float | None = None
    _phase: str | None = None
    _solved: bool = False

    def _event(self, t: float, name: str, **info: Any) -> dict[str, Any]:
        ev = {"t": t, "event": name, **info}
        self.events.append(ev)
        return ev

    def update(self, t: float, st: dict[str, Any]) -> list[dict[str, Any]]:
        """Take one status (at time ``t`` s); return the events it starts."""
        new: list[dict[str, Any]] = []
        session, phase = int(st.get("session", 0)), str(st.get("phase", ""))
        costs = [float(c) for c in st.get("trial_costs", [])]
        if session != self._session:
            if self._session is not None or session > 1:
                new.append(self._event(t, "relearn_start", session=session))
            first = self._session is None
            self._session, self._solved, self._kind, self._predicted = session, False, None, None
            # joining a session under way (a resumed learner, a late dashboard): its earlier trials
            # are known only by their costs
            self._ncosts = 0
            if first and costs:
                self._record_trials(t, session, costs, kind="unknown")
        if phase != self._phase:
            if phase.endswith("_trial"):
                self._kind = phase[: -len("_trial")]
                if phase == "variance_trial":
                    new.append(self._event(t, "variance_trial", session=session))
            elif phase == "operating":
                new.append(self._event(t, "handover", session=session))
            elif phase == "error":
                new.append(self._event(t, "error", session=session, message=st.get("message", "")))
            self._phase = phase
        if phase in ("policy_trial", "confirm_trial"):
            p = predicted_cost(str(st.get("message", "")))
            if p is not None:
                self._predicted = p
        if len(costs) > self._ncosts:
            self._record_trials(t, session, costs, kind=self._kind or "unknown")
        elif len(costs) < self._ncosts:  # the learner restarted the session's count
            self._ncosts = len(costs)
        solved = bool(st.get("solved", False))
        if solved and not self._solved and self.trials:
            self.trials[-1]["solved"] = True
            new.append(self._event(t, "solved", session=session, trial=self.trials[-1]["trial"]))
        self._solved = solved
        self.last = st
        return new

    def _record_trials(self, t: float, session: int, costs: list[float], kind: str) -> None:
        for i in range(self._ncosts, len(costs)):
            policy = kind in ("policy", "confirm")
            self.trials.append({"session": session, "trial": i, "kind": kind, "total_cost": costs[i],
                                "predicted_cost": self._predicted if policy else None, "solved": False, "t": t})
        self._ncosts = len(costs)

    def sessions(self) -> dict[int, list[dict[str, Any]]]:
        out: dict[int, list[dict[str, Any]]] = {}
        for r in self.trials:
            out.setdefault(r["session"], []).append(r)
        return out


@dataclass
class MonitorTrack:
    """Follows ``monitor/status``: the chi-squared / sigma-hat series and trigger events."""

    series: dict[str, list[Any]] = field(default_factory=lambda: {k: [] for k in (
        "t", "stamp_ns", "sigma_pi", "sigma_hat", "chi2", "lower", "upper", "triggered")})
    events: list[dict[str, Any]] = field(default_factory=list)
    state_names: list[str] = field(default_factory=list)
    window: int = 0
    _triggered: bool = False

    def update(self, t: float, st: dict[str, Any]) -> list[dict[str, Any]]:
        new = []
        self.state_names = list(st.get("state_names", self.state_names))
        self.window = int(st.get("window", self.window))
        ready = bool(st.get("ready", False))
        s = self.series
        stamp = st.get("header", {}).get("stamp", {})
        s["t"].append(t)
        s["stamp_ns"].append(int(stamp.get("sec", 0)) * 1_000_000_000 + int(stamp.get("nanosec", 0)))
        s["sigma_pi"].append(float(st.get("sigma_pi", float("nan"))))
        s["sigma_hat"].append(float(st["sigma_hat"]) if ready else None)
        s["chi2"].append([float(v) for v in st.get("chi2", [])] if ready else None)
        s["lower"].append(float(st["chi2_lower"]) if ready else None)
        s["upper"].append(float(st["chi2_upper"]) if ready else None)
        trig = bool(st.get("triggered", False))
        s["triggered"].append(trig)
        if trig and not self._triggered:
            ev = {"t": t, "event": "trigger", "sigma_hat": float(st.get("sigma_hat", float("nan")))}
            self.events.append(ev)
            new.append(ev)
        self._triggered = trig
        return new


def noise_sigma(measured: dict[int, list[float]], truth: dict[int, list[float]], stamps: list[int],
                window: int) -> list[float | None]:
    """Measured noise sigma at each of ``stamps``: RMS of (measured - true state) over all states and
    the last ``window`` samples (``joint_states`` vs ``ground_truth``, matched by stamp)."""
    import numpy as np

    keys = sorted(set(measured) & set(truth))
    if not keys:
        return [None] * len(stamps)
    sq = np.array([np.mean(np.square(np.subtract(measured[k], truth[k]))) for k in keys])
    csum = np.concatenate([[0.0], np.cumsum(sq)])
    pos = {k: i for i, k in enumerate(keys)}
    w = max(1, int(window))
    out: list[float | None] = []
    for s in stamps:
        i = pos.get(s)
        if i is None or i + 1 < w:
            out.append(None)
        else:
            out.append(float(np.sqrt((csum[i + 1] - csum[i + 1 - w]) / w)))
    return out
