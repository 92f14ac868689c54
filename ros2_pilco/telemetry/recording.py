"""Reading recordings back: decoded messages from a complete MCAP file or one cut short by a crash.

A complete file is read through its index (``mcap``'s seeking reader). A file without a
summary (the recorder was killed) is scanned from the start with the non-seeking reader
and read up to the end of its last whole record; what follows (a record cut in the middle)
is reported, not raised. Messages are decoded with ``mcap-ros2-support`` from the schemas
embedded in the file, so no ROS installation is needed to read one.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

log = logging.getLogger(__name__)


@dataclass
class Recording:
    """Every message of a recording, decoded, by topic: ``(log_time_ns, publish_time_ns, message)``."""

    path: Path
    complete: bool  # the file has its summary and footer
    topics: dict[str, str] = field(default_factory=dict)  # topic -> type name
    messages: dict[str, list[tuple[int, int, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    tail_error: str = ""  # why reading stopped before the end (a file cut short)

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, []))

    def of(self, topic: str) -> list[Any]:
        """The decoded messages of ``topic`` in the order recorded."""
        return [m for _, _, m in self.messages.get(topic, [])]


def has_summary(path: Path) -> bool:
    """Whether the file ends with an MCAP footer and magic (a recorder that finished)."""
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        try:
            return SeekingReader(f).get_summary() is not None
        except (McapError, EOFError, struct.error, ValueError, OSError):
            return False


def iter_raw(path: Path, tail: list[str] | None = None) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) of every message in file order; at a cut-off tail it stops and
    appends the reason to ``tail``."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        reader = NonSeekingReader(f, record_size_limit=1 << 30)
        it = reader.iter_messages(log_time_order=False)
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except (McapError, EOFError, struct.error, ValueError) as exc:
                if tail is not None:
                    tail.append(f"{type(exc).__name__}: {exc}".rstrip(": "))
                return
            yield item


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True).records:  # chunks skipped undecompressed
                if isinstance(rec, Metadata):
                    out[rec.name] = dict(rec.metadata)
        except Exception:  # noqa: BLE001 - a cut-off tail ends the scan
            pass
    return out


def read(path: Path | str, topics: set[str] | None = None) -> Recording:
    """Decode the recording at ``path`` (only ``topics`` if given)."""
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    rec = Recording(path, complete=has_summary(path), metadata=_metadata(path))
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    tail: list[str] = []
    for schema, channel, message in iter_raw(path, tail):
        if topics is not None and channel.topic not in topics:
            continue
        dec = decoders.get(channel.id)
        if dec is None:
            dec = factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise ValueError(f"{path}: no decoder for {channel.topic} ({channel.message_encoding})")
            decoders[channel.id] = dec
            rec.topics[channel.topic] = schema.name if schema else ""
        rec.messages.setdefault(channel.topic, []).append((message.log_time, message.publish_time, dec(message.data)))
    rec.tail_error = "; ".join(tail)
    if not rec.complete:
        log.warning("%s has no summary (the recorder was stopped without closing it): read %d messages "
                    "up to its last complete chunk%s", path, sum(len(v) for v in rec.messages.values()),
                    f" ({rec.tail_error})" if rec.tail_error else "")
    return rec


def repair(src: Path, dst: Path) -> tuple[int, bool]:
    """Rewrite the readable part of ``src`` into a complete, indexed ``dst``: same schemas, channels,
    metadata and messages. Returns (messages, whether ``src`` was complete already)."""
    from mcap.writer import Writer

    if src.resolve() == dst.resolve():
        raise ValueError("--repair writes a new file: give another -o")
    complete = has_summary(src)
    meta = _metadata(src)
    n = 0
    with open(dst, "wb") as out:
        w = Writer(out)
        w.start(profile="ros2", library="ros2_pilco recorder (repaired)")
        for name, data in meta.items():
            w.add_metadata(name, data)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in iter_raw(src):
            if channel.id not in channels:
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(schema.id, 0) if schema else 0,
                                                          dict(channel.metadata))
            w.add_message(channels[channel.id], log_time=message.log_time, data=message.data,
                          publish_time=message.publish_time, sequence=message.sequence)
            n += 1
        w.finish()
    return n, complete
