"""Reading a flight record, whole or cut short, and writing a clean copy of a cut one.

A file from a killed process has no summary or footer and may end inside a chunk. We read it
front to back with mcap's :class:`~mcap.stream_reader.StreamReader` (which needs no summary)
and stop at the first record that cannot be read: every complete chunk before it (everything
up to the recorder's last flush) is returned, and :attr:`FlightReader.truncated` says why the
rest is missing. :func:`recover` writes those records to a new, properly finished file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

__all__ = ["FlightError", "FlightReader", "Flight", "read_flight", "recover", "RecoverResult"]


class FlightError(Exception):
    """A file that is not a flight record at all (missing, not MCAP); one line, names the file."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"flight {str(path)!r}: {reason}")
        self.path, self.reason = path, reason


class FlightReader:
    """Iterate ``(topic, log_time_ns, decoded)`` in file order; JSON topics decode to dicts,
    protobuf ones to message objects. After iterating: :attr:`truncated` (None when the file
    ended properly, else the reason), :attr:`metadata`, :attr:`channels`, :attr:`profile`."""

    def __init__(self, path: Path | str, topics: Iterable[str] | None = None, decode: bool = True) -> None:
        self.path = Path(path)
        if self.path.is_dir():  # e.g. the --log directory itself: point at what it holds
            records = sorted(self.path.glob("*.mcap"))
            if not records:
                held = "it holds no .mcap file"
            elif len(records) == 1:
                held = f"it holds {str(records[0])!r}"
            else:
                held = f"it holds {len(records)} flight records, the last by name {str(records[-1])!r}"
            raise FlightError(self.path, f"is a directory, not a flight record ({held})")
        if not self.path.is_file():
            raise FlightError(self.path, "no such file")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic[:5] != b"\x89MCAP":
            raise FlightError(self.path, "not an MCAP file (bad magic)")
        self.topics = set(topics) if topics is not None else None
        self.decode = decode
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.profile = ""
        self.truncated: str | None = None
        self.n_messages = 0
        self.counts: dict[str, int] = {}  # every topic's messages, read or not
        self._decoders: dict[int, Any] = {}
        self._pb = DecoderFactory()

    def _decoder(self, channel: Channel):
        d = self._decoders.get(channel.id)
        if d is None:
            if channel.message_encoding == "json":
                d = json.loads
            else:
                d = self._pb.decoder_for(channel.message_encoding, self.schemas.get(channel.schema_id))
                if d is None:
                    d = bytes
            self._decoders[channel.id] = d
        return d

    def records(self) -> Iterator[Any]:
        """Every record up to the end or the first unreadable one (then :attr:`truncated` is set)."""
        footer = False
        with open(self.path, "rb") as f:
            try:
                for rec in StreamReader(f, validate_crcs=True, record_size_limit=1 << 30).records:
                    if isinstance(rec, Footer):
                        footer = True
                    yield rec
            except Exception as e:  # McapError, EOF, CRC, zstd, struct errors: any corruption ends the readable part
                self.truncated = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                return
        if not footer:
            self.truncated = "no footer (the recorder did not finish)"

    def front_metadata(self) -> dict[str, dict[str, str]]:
        """The metadata the recorder writes before any message, without reading the rest."""
        out: dict[str, dict[str, str]] = {}
        for rec in self.records():
            if isinstance(rec, Metadata):
                out[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message):
                break
        return out

    def __iter__(self) -> Iterator[tuple[str, int, Any]]:
        for rec in self.records():
            if isinstance(rec, Message):
                ch = self.channels.get(rec.channel_id)
                if ch is None:
                    continue
                self.counts[ch.topic] = self.counts.get(ch.topic, 0) + 1
                if self.topics is not None and ch.topic not in self.topics:
                    continue
                self.n_messages += 1
                yield ch.topic, rec.log_time, (self._decoder(ch)(rec.data) if self.decode else rec.data)
            elif isinstance(rec, Schema):
                self.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                self.channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
            elif type(rec).__name__ == "Header":
                self.profile = rec.profile


@dataclass
class Flight:
    """A whole record in memory: ``messages[topic]`` is a list of ``(log_time_ns, decoded)``."""

    path: Path
    metadata: dict[str, dict[str, str]]
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    truncated: str | None = None
    profile: str = ""
    counts: dict[str, int] = field(default_factory=dict)

    def meta(self, name: str, key: str, default: Any = None) -> Any:
        """A metadata value, parsed from JSON when it is JSON."""
        v = self.metadata.get(name, {}).get(key)
        if v is None:
            return default
        try:
            return json.loads(v)
        except ValueError:
            return v

    def topic(self, name: str) -> list[tuple[int, Any]]:
        return self.messages.get(name, [])


def read_flight(path: Path | str, topics: Iterable[str] | None = None) -> Flight:
    r = FlightReader(path, topics)
    msgs: dict[str, list[tuple[int, Any]]] = {}
    for topic, t, m in r:
        msgs.setdefault(topic, []).append((t, m))
    return Flight(Path(path), r.metadata, msgs, r.truncated, r.profile, r.counts)


@dataclass(frozen=True, slots=True)
class RecoverResult:
    out: Path
    messages: int
    metadata: int
    truncated: str | None


def recover(src: Path | str, dst: Path | str) -> RecoverResult:
    """Copy every readable record of ``src`` into a new, finished MCAP ``dst`` (with summary,
    indexes and footer). ``src`` may be whole (the copy is then equivalent) or cut short."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise FlightError(src, "recover needs a different output file")
    r = FlightReader(src, decode=False)
    n_msgs = n_meta = 0
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        started = False
        for rec in r.records():
            if type(rec).__name__ == "Header":
                w.start(profile=rec.profile, library=rec.library)
                started = True
                continue
            if not started:
                w.start()
                started = True
            if isinstance(rec, Schema):
                if rec.id not in schema_map:
                    schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channel_map:
                    channel_map[rec.id] = w.register_channel(rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0), dict(rec.metadata))
            elif isinstance(rec, Message):
                if rec.channel_id in channel_map:
                    w.add_message(channel_map[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n_msgs += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
                n_meta += 1
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
        if not started:
            w.start()
        w.finish()
    return RecoverResult(dst, n_msgs, n_meta, r.truncated)
