"""``ros2-pilco dashboard``: a live view of the running system in the browser.

One process: an rclpy node (``dashboard``, spinning in a thread of its own) subscribes to
``ground_truth``, ``learner/status`` and ``monitor/status``; an aiohttp server on localhost
serves the page and its assets (packaged in ``telemetry/static``, uPlot vendored: nothing
is fetched from the internet) and pushes updates over a WebSocket at most ``FRAME_HZ`` times a
second. A new browser gets the history kept so far, then only what is new.

Each frame carries the ROS publish time of its newest message, so the page shows the update
latency (message published -> drawn). ``/api/state`` returns the same state as JSON.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from ros2_pilco.telemetry import derive

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parent / "static"
FRAME_HZ = 20.0


def _finite(v: Any) -> Any:
    """JSON has no NaN/inf: None instead (recursively)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    return v


class DashboardState:
    """What the page shows, fed by the node's callbacks (any thread), read by the server."""

    def __init__(self, *, namespace: str, plant: dict[str, Any], history_seconds: float = 600.0,
                 max_points: int = 20000) -> None:
        self.lock = threading.Lock()
        self.namespace = namespace
        self.plant = plant  # {"name", "pole_length"} for the drawing
        self.history_seconds = history_seconds
        self.learner = derive.LearnerTrack()
        self.monitor = derive.MonitorTrack()
        self.points: deque[dict[str, Any]] = deque(maxlen=max_points)  # monitor samples for the plots
        self.events: deque[dict[str, Any]] = deque(maxlen=500)
        self.truth: dict[str, Any] | None = None
        self.samples = 0
        self.status: dict[str, Any] | None = None
        self.seq = 0  # bumps on every change; frames carry it
        self.t0 = time.time()
        self._new_points: list[dict[str, Any]] = []
        self._new_events: list[dict[str, Any]] = []
        self._status_changed = self._trials_changed = False
        self._newest_publish_ns = 0

    # ---- inputs (node thread) -------------------------------------------------------------
    def _published(self, publish_ns: int) -> None:
        self._newest_publish_ns = max(self._newest_publish_ns, int(publish_ns))
        self.seq += 1

    def on_truth(self, msg: dict[str, Any], publish_ns: int) -> None:
        with self.lock:
            self.samples += 1
            self.truth = {"t": derive.stamp_seconds(msg), "name": msg["name"], "position": msg["position"],
                          "velocity": msg["velocity"], "effort": msg["effort"], "n": self.samples}
            self._published(publish_ns)

    def on_learner(self, msg: dict[str, Any], publish_ns: int) -> None:
        with self.lock:
            t = time.time() - self.t0
            ntrials = len(self.learner.trials)
            for ev in self.learner.update(t, msg):
                self._event(ev)
            if len(self.learner.trials) != ntrials or (self.learner.trials and msg.get("solved")):
                self._trials_changed = True
            self.status = dict(msg, progress_info=progress(msg))
            self._status_changed = True
            self._published(publish_ns)

    def on_monitor(self, msg: dict[str, Any], publish_ns: int) -> None:
        with self.lock:
            t = derive.stamp_seconds(msg)
            for ev in self.monitor.update(t, msg):
                self._event(dict(ev, t_sim=t))
            ser = self.monitor.series
            point = {"t": t, "chi2": ser["chi2"][-1], "lower": ser["lower"][-1], "upper": ser["upper"][-1],
                     "sigma_hat": ser["sigma_hat"][-1], "sigma_pi": ser["sigma_pi"][-1], "ready": msg.get("ready"),
                     "triggered": msg.get("triggered")}
            for k in ser:  # the dashboard keeps its own bounded copy (points)
                ser[k].clear()
            self.points.append(point)
            while self.points and self.points[0]["t"] < t - self.history_seconds:
                self.points.popleft()
            self._new_points.append(point)
            self.state_names = list(msg.get("state_names", []))
            self._published(publish_ns)

    def _event(self, ev: dict[str, Any]) -> None:
        ev = dict(ev, wall=time.time())
        self.events.append(ev)
        self._new_events.append(ev)

    # ---- outputs (server) -----------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            return _finite({"type": "snapshot", "seq": self.seq, "namespace": self.namespace, "plant": self.plant,
                            "truth": self.truth, "samples": self.samples, "status": self.status,
                            "trials": self.learner.trials, "points": list(self.points),
                            "state_names": getattr(self, "state_names", []), "events": list(self.events),
                            "publish_ns": self._newest_publish_ns, "sent_ns": time.time_ns()})

    def frame(self) -> dict[str, Any] | None:
        """What changed since the last frame (None: nothing)."""
        with self.lock:
            if not (self._new_points or self._new_events or self._status_changed or self._trials_changed
                    or self.truth is not None and self.truth["n"] != getattr(self, "_sent_truth", None)):
                return None
            f = {"type": "update", "seq": self.seq, "truth": self.truth, "samples": self.samples,
                 "points": self._new_points, "events": self._new_events,
                 "state_names": getattr(self, "state_names", []), "publish_ns": self._newest_publish_ns,
                 "sent_ns": time.time_ns()}
            if self._status_changed:
                f["status"] = self.status
            if self._trials_changed:
                f["trials"] = self.learner.trials
            self._new_points, self._new_events = [], []
            self._status_changed = self._trials_changed = False
            self._sent_truth = self.truth["n"] if self.truth else None
            return _finite(f)


def progress(status: dict[str, Any]) -> dict[str, Any]:
    """Progress of the learner's session from its status (ros2_pilco_msgs/LearnerStatus as a
    dict), for the progress bar: the running policy search's iteration of its maximum, else
    the policy trials done of the session's maximum, and the estimated seconds left."""
    out: dict[str, Any] = {}
    it, iters = int(status.get("search_iteration", 0)), int(status.get("search_max_iterations", 0))
    done, trials = int(status.get("policy_trials", 0)), int(status.get("max_trials", 0))
    if iters > 0:
        out["fraction"] = min(1.0, it / iters)
        best = status.get("best_predicted_cost")
        cost = f", predicted cost {best:.3f}" if isinstance(best, float) and math.isfinite(best) else ""
        out["label"] = f"policy trial {done + 1} of {trials}: search iteration {it} of {iters}{cost}"
    elif trials > 0 and status.get("phase") not in ("operating", "idle"):
        out["fraction"] = min(1.0, done / trials)
        out["label"] = f"policy trial {done} of {trials}"
    eta = status.get("eta_seconds")
    if isinstance(eta, (int, float)) and math.isfinite(eta) and eta >= 0:
        out["eta_seconds"] = float(eta)
    return out


def make_dashboard_node(state: DashboardState):
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from ros2_pilco_msgs.msg import LearnerStatus, TrackerStatus
    from sensor_msgs.msg import JointState

    # reliable like the publishers (conversions.SENSOR_QOS / STATUS_QOS), deeper: a burst while the
    # page is drawn is queued here, not lost; a reliable keep-last reader never holds a writer back
    qos = QoSProfile(depth=200, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)

    class DashboardNode(Node):
        def __init__(self) -> None:
            super().__init__("dashboard")
            ns = state.namespace.rstrip("/")
            for cls, topic, handler in ((JointState, f"{ns}/ground_truth", state.on_truth),
                                        (LearnerStatus, f"{ns}/learner/status", state.on_learner),
                                        (TrackerStatus, f"{ns}/monitor/status", state.on_monitor)):
                self.create_subscription(cls, topic, self._cb(handler), qos)

        @staticmethod
        def _cb(handler):
            def on_message(msg: Any, info: dict[str, Any]) -> None:
                handler(derive.fields(msg), int(info.get("source_timestamp", 0) or 0))
            return on_message

    return DashboardNode()


# ------------------------------------------------------------------------------ web server
def make_app(state: DashboardState):
    from aiohttp import WSMsgType, web

    clients: set[web.WebSocketResponse] = set()

    async def index(_request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def api_state(_request: web.Request) -> web.Response:
        return web.json_response(state.snapshot())

    async def ws_handler(request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=1 << 20)
        await ws.prepare(request)
        await ws.send_str(json.dumps(state.snapshot()))
        clients.add(ws)
        try:
            async for msg in ws:  # the page sends nothing but pings; read to notice a close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            clients.discard(ws)
        return ws

    async def pusher(app: web.Application) -> None:
        period = 1.0 / FRAME_HZ
        while True:
            await asyncio.sleep(period)
            if not clients:
                state.frame()  # drop what no one is watching; a new page gets the snapshot
                continue
            f = state.frame()
            if f is None:
                continue
            text = json.dumps(f)
            for ws in list(clients):
                if ws.closed:
                    clients.discard(ws)
                    continue
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    clients.discard(ws)

    async def start_pusher(app: web.Application) -> None:
        app["pusher"] = asyncio.create_task(pusher(app))

    async def stop(app: web.Application) -> None:
        app["pusher"].cancel()
        for ws in list(clients):
            await ws.close()

    app = web.Application()
    app["namespace"] = state.namespace
    app.router.add_get("/", index)
    app.router.add_get("/api/state", api_state)
    app.router.add_get("/ws", ws_handler)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.on_startup.append(start_pusher)
    app.on_shutdown.append(stop)
    return app


def plant_info(scenario: str | None) -> dict[str, Any]:
    """What the drawing needs from the scenario: the plant's name and pole/pendulum length."""
    if not scenario:
        return {"name": None, "pole_length": 0.5}
    from ros2_pilco.core.config.scenario import load_scenario

    scn = load_scenario(scenario)
    return {"name": scn.plant.name, "pole_length": float(dict(scn.plant.params).get("l", 0.5))}


def run(*, host: str = "127.0.0.1", port: int = 8080, namespace: str = "/pilco", scenario: str | None = None,
        history_seconds: float = 600.0, ros_args: list[str] | None = None) -> int:
    """Serve until Ctrl-C / SIGTERM; return the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    state = DashboardState(namespace=namespace, plant=plant_info(scenario), history_seconds=history_seconds)
    rclpy.init(args=[sys.argv[0], "--ros-args", *ros_args] if ros_args else None,
               signal_handler_options=SignalHandlerOptions.NO)
    node = make_dashboard_node(state)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop_spin = threading.Event()

    def spin() -> None:
        try:
            while not stop_spin.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    spinner = threading.Thread(target=spin, name="dashboard-ros", daemon=True)
    spinner.start()
    try:
        asyncio.run(_serve(make_app(state), host, port, node))
    finally:
        stop_spin.set()
        spinner.join(timeout=5)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


async def _serve(app, host: str, port: int, node) -> None:
    from aiohttp import web

    runner = web.AppRunner(app, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise ValueError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    bound = runner.addresses[0][1] if runner.addresses else port
    name = "localhost" if host in ("127.0.0.1", "::1", "localhost") else host
    node.get_logger().info(f"dashboard at http://{name}:{bound}/ (the system in {app['namespace']})")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await stop.wait()
    node.get_logger().info("dashboard stopping")
    await runner.cleanup()


def main(argv: list[str] | None = None) -> int:
    """``python -m ros2_pilco.telemetry.dashboard`` / ``ros2 run ros2_pilco dashboard``."""
    import argparse

    from ros2_pilco.nodes.start import _interrupted

    signal.signal(signal.SIGINT, _interrupted)  # Ctrl-C while importing: exit 0 like the nodes
    p = argparse.ArgumentParser(prog="ros2-pilco dashboard", description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--namespace", default="/pilco")
    p.add_argument("--scenario", default=None)
    p.add_argument("--history", type=float, default=600.0)
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, dest="ros_args", default=[])
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return run(host=a.host, port=a.port, namespace=a.namespace, scenario=a.scenario,
                   history_seconds=a.history, ros_args=a.ros_args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"ros2-pilco dashboard: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
