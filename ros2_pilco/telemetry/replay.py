"""``ros2-pilco plot``: the figures of ``learn`` and ``adapt``, drawn from an MCAP recording.

The learning curve of each learning session comes from ``learner/status`` (:class:`derive.LearnerTrack`);
the sigma-hat, chi-squared and cost-over-time figures from ``monitor/status`` with the trigger,
relearning and hand-over events. The "true sigma" line is the noise actually measured: the RMS
of ``joint_states`` minus ``ground_truth`` over the monitor's window. Time is seconds since
the recording's first message (receive time). Figures are drawn by ``ros2_pilco.plots``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

from ros2_pilco import plots
from ros2_pilco.telemetry import derive, recording


def summarise(rec: recording.Recording, namespace: str | None = None) -> dict[str, Any]:
    """Trials, events and the monitor's series of a recording (times in s since its first message)."""
    ns = (namespace or rec.metadata.get("ros2_pilco", {}).get("namespace") or "/pilco").rstrip("/")
    t0 = min((v[0][0] for v in rec.messages.values() if v), default=0)
    learner, monitor = derive.LearnerTrack(), derive.MonitorTrack()
    for log_time, _, msg in rec.messages.get(f"{ns}/learner/status", []):
        learner.update((log_time - t0) * 1e-9, derive.fields(msg))
    for log_time, _, msg in rec.messages.get(f"{ns}/monitor/status", []):
        monitor.update((log_time - t0) * 1e-9, derive.fields(msg))

    def states(topic: str) -> dict[int, list[float]]:
        out = {}
        for _, _, m in rec.messages.get(topic, []):
            out[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = list(m.position) + list(m.velocity)
        return out

    true_sigma = derive.noise_sigma(states(f"{ns}/joint_states"), states(f"{ns}/ground_truth"),
                                    monitor.series["stamp_ns"], monitor.window)
    return {"namespace": ns, "learner": learner, "monitor": monitor, "true_sigma": true_sigma}


def plot_recording(path: Path, out: Path, namespace: str | None = None) -> Iterator[str]:
    """Write the figures of the recording at ``path`` into ``out``; yield one line per figure."""
    rec = recording.read(path)
    if not rec.complete:
        yield f"{path} was not closed (recorder killed?): using the {sum(map(len, rec.messages.values()))} " \
              f"messages up to its last complete chunk"
    s = summarise(rec, namespace)
    out.mkdir(parents=True, exist_ok=True)
    learner: derive.LearnerTrack = s["learner"]
    monitor: derive.MonitorTrack = s["monitor"]
    for session, trials in sorted(learner.sessions().items()):
        name = "learning_curve.png" if session == min(learner.sessions()) else f"learning_curve_s{session:03d}.png"
        p = plots.learning_curve(trials, out / name, f"{path.name}: learning session {session}")
        yield f"{p}: {len(trials)} trials of session {session}"
    if not learner.trials:
        yield f"no learner/status trials in {path}: no learning curve"
    ser = monitor.series
    if not any(c is not None for c in ser["chi2"]):
        yield f"no ready monitor/status samples in {s['namespace']} in {path}: no chi-squared / sigma figures"
        return
    events = sorted(monitor.events + [dict(e, event="relearn_end") if e["event"] == "handover" else e
                                      for e in learner.events if e["event"] in ("relearn_start", "handover")
                                      and e.get("session", 1) > 1], key=lambda e: e["t"])
    summary = {
        "series": {"t": ser["t"], "true_sigma": s["true_sigma"], "sigma_pi": ser["sigma_pi"],
                   "sigma_hat": ser["sigma_hat"], "lower": ser["lower"], "upper": ser["upper"], "chi2": ser["chi2"]},
        "events": events,
        "settings": {"plant": {"state_names": monitor.state_names}},
        "trials": [dict(r, operate_time=r["t"]) for r in learner.trials],
    }
    for p in plots.adaptation(summary, out, time_label="time since the recording started [s]",
                              cost_label="trial cost (learner)"):
        yield f"{p}"
    yield "events: " + (", ".join(f"{e['event']} at {e['t']:.1f} s" for e in events) or "none")
