"""``ros2-pilco record``: record the graph's topics to an MCAP file in the ROS 2 bag format.

An rclpy node that discovers topics as they appear (every ``discovery_period`` s; nodes may
start after the recorder) and records every topic in its namespace (default ``/pilco``),
``/diagnostics`` and ``/clock``, or the ``--topics`` given. Messages are taken as serialized
CDR (``raw=True``: no decode and re-encode) and written as rosbag2's MCAP storage writes
them: profile ``ros2``, schemas in ``ros2msg`` encoding with their dependencies
(:mod:`.schemas`), channels in ``cdr`` with ``offered_qos_profiles`` and ``topic_type_hash``
metadata, a ``rosbag2`` metadata record naming the distribution. ``ros2 bag info/play``,
Foxglove and PlotJuggler open the file; custom ``ros2_pilco_msgs`` types decode from the
embedded schemas.

QoS: each subscription asks for what the topic's publishers offer (rosbag2's rule: reliable
when all publishers are, transient local when all are, so latched ``policy``/``model``
arrive on joining) with a deep queue (``queue_depth``), so a briefly busy recorder loses
nothing.

Crash safety: messages are gathered in chunks (zstd-compressed by default); a chunk is
closed and written, and the file flushed and fsync'd, at least every ``flush_period``
seconds and whenever it reaches ``chunk_size`` bytes. A recorder killed with ``kill -9``
leaves a file without a summary that holds every chunk written before: readers scan it
linearly (``mcap``'s non-seeking reader, rosbag2's fallback scan; :mod:`.recording`), and
``ros2-pilco record --repair`` rewrites it with its index. Ctrl-C (SIGINT/SIGTERM) writes
the summary and footer and exits 0.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Sequence

DEFAULT_TOPICS = ("/diagnostics", "/clock")
PROFILE = "ros2"


@dataclass
class TopicStats:
    type_name: str
    channel_id: int
    count: int = 0
    bytes: int = 0
    gaps: int = 0  # messages missing by the publishers' sequence numbers (single-publisher topics)
    last_seq: int | None = None


@dataclass
class RecorderOptions:
    output: Path
    namespace: str = "/pilco"
    topics: tuple[str, ...] = ()  # explicit topic list; empty: the namespace, /diagnostics, /clock
    all_topics: bool = False
    chunk_size: int = 1024 * 1024
    flush_period: float = 1.0
    compression: str = "zstd"
    queue_depth: int = 1000
    discovery_period: float = 0.2
    metadata: dict[str, str] = field(default_factory=dict)


def wanted(topic: str, opts: RecorderOptions) -> bool:
    """Whether ``topic`` is recorded under ``opts``."""
    if opts.topics:
        return topic in opts.topics
    if opts.all_topics:
        return True
    ns = opts.namespace.rstrip("/")
    return topic in DEFAULT_TOPICS or (bool(ns) and topic.startswith(ns + "/"))


def resolve_topics(topics: Sequence[str], namespace: str) -> tuple[str, ...]:
    """Topic names relative to ``namespace`` unless they start with '/'."""
    ns = namespace.rstrip("/")
    return tuple(t if t.startswith("/") else f"{ns}/{t}" for t in topics)


class McapSink:
    """The MCAP writer with the chunk/flush policy and rosbag2's records; thread-safe."""

    def __init__(self, path: Path, *, chunk_size: int, compression: str, metadata: dict[str, str]) -> None:
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}, got {compression!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: BinaryIO = open(path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp[compression])
        self._writer.start(profile=PROFILE, library=f"ros2_pilco recorder, {_mcap_library()}")
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._closed = False
        self._writer.add_metadata("rosbag2", {"ROS_DISTRO": os.environ.get("ROS_DISTRO", "jazzy")})
        if metadata:
            self._writer.add_metadata("ros2_pilco", dict(metadata))
        self.flush()

    def add_channel(self, topic: str, type_name: str, qos_yaml: str, type_hash: str) -> int:
        from ros2_pilco.telemetry.schemas import ros2msg_schema

        with self._lock:
            sid = self._schemas.get(type_name)
            if sid is None:
                sid = self._writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
                self._schemas[type_name] = sid
            cid = self._writer.register_channel(topic, "cdr", sid, {"offered_qos_profiles": qos_yaml,
                                                                   "topic_type_hash": type_hash})
        self.flush()  # the channel reaches the disk before any of its messages
        return cid

    def write(self, channel_id: int, data: bytes, log_time: int, publish_time: int, sequence: int) -> None:
        with self._lock:
            if not self._closed:
                self._writer.add_message(channel_id, log_time=log_time, data=data, publish_time=publish_time,
                                         sequence=sequence & 0xFFFFFFFF)

    def flush(self) -> None:
        """Close the chunk in progress, write it and fsync: everything so far survives a crash.
        The fsync runs outside the lock, so messages keep arriving while the disk catches up."""
        with self._lock:
            if self._closed:
                return
            self._writer.flush()
            fd = self._file.fileno()
        try:
            os.fsync(fd)
        except OSError:  # closed meanwhile: close() synced it
            pass

    def flush_every(self, period: float, stop: threading.Event) -> threading.Thread:
        """Flush from a thread of its own every ``period`` s until ``stop`` is set."""
        def loop() -> None:
            while not stop.wait(period):
                self.flush()

        t = threading.Thread(target=loop, name="mcap-flush", daemon=True)
        t.start()
        return t

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def _mcap_library() -> str:
    try:
        from importlib.metadata import version

        return f"mcap {version('mcap')}"
    except Exception:  # noqa: BLE001 - only a label
        return "mcap"


def _message_class(type_name: str) -> Any:
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def make_recorder_node(opts: RecorderOptions):
    """The recorder node (built here so that importing this module needs no rclpy)."""
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ros2_pilco.telemetry.schemas import SchemaError, qos_yaml

    class RecorderNode(Node):
        def __init__(self) -> None:
            super().__init__("recorder")
            self.opts = opts
            self.sink = McapSink(opts.output, chunk_size=opts.chunk_size, compression=opts.compression,
                                 metadata=opts.metadata)
            self.stats: dict[str, TopicStats] = {}
            self.skipped: dict[str, str] = {}  # topic -> why it is not recorded (logged once)
            self.subs: list[Any] = []
            self.started = time.monotonic()
            self.create_timer(opts.discovery_period, self._discover)
            self.stop_flushing = threading.Event()
            self.flusher = self.sink.flush_every(opts.flush_period, self.stop_flushing)
            what = ", ".join(opts.topics) if opts.topics else "every topic" if opts.all_topics else \
                f"every topic under {opts.namespace.rstrip('/') or '/'}, {', '.join(DEFAULT_TOPICS)}"
            self.get_logger().info(f"recording {what} to {opts.output}")
            self._discover()

        def _discover(self) -> None:
            for topic, types in self.get_topic_names_and_types():
                if topic in self.stats or topic in self.skipped or not wanted(topic, self.opts):
                    continue
                infos = self.get_publishers_info_by_topic(topic)
                if not infos:
                    continue  # only subscribers so far: wait for a publisher to learn its QoS
                if len(types) > 1:
                    self.get_logger().warning(f"{topic} has several types {types}; recording {types[0]}")
                self._subscribe(topic, types[0], infos)

        def _subscribe(self, topic: str, type_name: str, infos: list[Any]) -> None:
            try:
                cls = _message_class(type_name)
                reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
                latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
                qos = QoSProfile(depth=self.opts.queue_depth, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
                cid = self.sink.add_channel(topic, type_name, qos_yaml([i.qos_profile for i in infos]),
                                            str(infos[0].topic_type_hash))
            except (ImportError, AttributeError, ValueError, SchemaError) as exc:
                self.skipped[topic] = str(exc)
                self.get_logger().warning(f"not recording {topic} ({type_name}): {exc}")
                return
            st = TopicStats(type_name, cid)
            self.stats[topic] = st
            clock = self.get_clock()
            sink = self.sink
            sub: list[Any] = []

            def on_message(data: bytes, info: dict[str, Any]) -> None:
                now = clock.now().nanoseconds
                seq = int(info.get("publication_sequence_number", 0) or 0)
                if seq >= 2**63:  # rmw: sequence numbers unsupported
                    seq = 0
                # sequence numbers count per publisher: gaps mean loss only while there is one
                if sub and sub[0].get_publisher_count() == 1:
                    if seq and st.last_seq is not None and seq > st.last_seq + 1:
                        st.gaps += seq - st.last_seq - 1
                    st.last_seq = seq or st.last_seq
                else:
                    st.last_seq = None
                sink.write(st.channel_id, data, now, int(info.get("source_timestamp", now) or now), seq)
                st.count += 1
                st.bytes += len(data)

            sub.append(self.create_subscription(cls, topic, on_message, qos, raw=True))
            self.subs.append(sub[0])
            self.get_logger().info(f"recording {topic} [{type_name}] ({'reliable' if reliable else 'best effort'}"
                                   f"{', transient local' if latched else ''})")

        def summary(self) -> str:
            total = sum(s.count for s in self.stats.values())
            gaps = {t: s.gaps for t, s in self.stats.items() if s.gaps}
            secs = time.monotonic() - self.started
            lost = ", ".join(f"{t}: {n}" for t, n in gaps.items()) or "none"
            return (f"{total} messages on {len(self.stats)} topics in {secs:.1f} s "
                    f"({os.path.getsize(self.opts.output) / 1e6:.2f} MB) -> {self.opts.output}; "
                    f"missing by the publishers' sequence numbers: {lost}")

        def close(self) -> None:
            """Write the summary and footer (run_node calls this on Ctrl-C / SIGTERM)."""
            self.stop_flushing.set()
            self.flusher.join(timeout=10)
            self.sink.close()
            self.get_logger().info(f"recorded {self.summary()}")

    return RecorderNode()


# ------------------------------------------------------------------------------ command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", default=None, help="MCAP file to write (default: pilco_<date>_<time>.mcap)")
    p.add_argument("--topics", nargs="+", default=None,
                   help="record only these topics (relative to --namespace unless they start with '/')")
    p.add_argument("--all", action="store_true", dest="all_topics", help="record every topic of the graph")
    p.add_argument("--namespace", default="/pilco", help="namespace whose topics are recorded")
    p.add_argument("--chunk-size", type=int, default=1024 * 1024, help="bytes of messages per MCAP chunk")
    p.add_argument("--flush-period", type=float, default=1.0,
                   help="seconds between chunk writes + fsync: at most this much is lost if the recorder is killed")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression")
    p.add_argument("--queue-depth", type=int, default=1000, help="subscription queue depth per topic")
    p.add_argument("--scenario", default=None, help="scenario name/file stored in the file's metadata "
                                                    "(used by `ros2-pilco plot`)")
    p.add_argument("--repair", metavar="BROKEN_MCAP", default=None,
                   help="do not record: rewrite a recording cut short by a crash (no summary) with its index "
                        "into --output")
    p.add_argument("--ros-args", nargs=argparse.REMAINDER, dest="ros_args", default=[],
                   help="ROS arguments for the node, e.g. --ros-args -p use_sim_time:=true")


def options_from_args(args: argparse.Namespace) -> RecorderOptions:
    if args.flush_period <= 0 or args.chunk_size <= 0 or args.queue_depth <= 0:
        raise ValueError("--flush-period, --chunk-size and --queue-depth must be > 0")
    out = Path(args.output or time.strftime("pilco_%Y%m%d_%H%M%S.mcap"))
    meta = {"namespace": args.namespace}
    if args.scenario:
        meta["scenario"] = str(args.scenario)
    return RecorderOptions(output=out, namespace=args.namespace,
                           topics=resolve_topics(args.topics or (), args.namespace),
                           all_topics=args.all_topics, chunk_size=args.chunk_size, flush_period=args.flush_period,
                           compression=args.compression, queue_depth=args.queue_depth, metadata=meta)


def run(args: argparse.Namespace) -> int:
    """``ros2-pilco record``: record until Ctrl-C (or repair a file with ``--repair``)."""
    ros_args = list(args.ros_args or [])
    if args.repair:
        from ros2_pilco.telemetry.recording import repair

        if not args.output:
            raise ValueError("--repair needs -o/--output for the repaired file")
        n, complete = repair(Path(args.repair), Path(args.output))
        state = "was complete" if complete else "had no summary (cut short)"
        print(f"{args.repair} {state}: {n} messages -> {args.output}", flush=True)
        return 0
    opts = options_from_args(args)
    from ros2_pilco.nodes.runtime import run_node

    return run_node(lambda: make_recorder_node(opts), [sys.argv[0], "--ros-args", *ros_args] if ros_args else None)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ros2_pilco.telemetry.recorder`` / ``ros2 run ros2_pilco recorder``; Ctrl-C during
    the imports exits 0 like the nodes (``nodes.start``)."""
    from ros2_pilco.nodes.start import _interrupted

    signal.signal(signal.SIGINT, _interrupted)
    p = argparse.ArgumentParser(prog="ros2-pilco record", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return run(args)
    except (ValueError, OSError) as exc:
        print(f"ros2-pilco record: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
