"""Read synchronized sensor logs from MCAP files as one time-ordered stream of typed events.

``LogReader(path)`` inspects the file (topics, types, counts), picks the topics by message type
(or as named), then iterates :mod:`data.events` in order of *sensor* time (``header.stamp``),
through a bounded reorder buffer so memory does not grow with the log. Per topic it counts and
drops non-finite samples, stamps that go backwards or repeat, and measures gaps and rate jitter
(:class:`StreamStats`); :class:`ReadReport` says how much of the file was read.

Damaged files are read as far as they are intact (the non-seeking ``StreamReader`` needs no
summary): a truncated file or a chunk whose CRC or compression fails gives a :class:`LogWarning`
saying what was lost; a channel whose schema cannot be decoded is skipped with a warning naming
it. A read that stops early is never silent: the report's ``complete`` is False and a warning
says so.
"""

from __future__ import annotations

import heapq
import math
import os
import struct
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from data.adapters import KINDS, InvalidCalibration, NonFiniteSample, adapter_for
from data.decoders import make_factories
from data.errors import LogFormatError, TopicError
from data.events import Event, TransformEvent


class LogWarning(UserWarning):
    """Something in a log was damaged, dropped or skipped; the message says what."""


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    schema_name: str
    message_encoding: str
    count: int
    kind: str | None  # event kind (data.adapters.KINDS) or None if we do not read this type


@dataclass(frozen=True)
class LogSummary:
    path: Path
    topics: tuple[TopicInfo, ...]
    has_summary: bool  # False: counts come from a scan of a file without (valid) summary

    def table(self) -> str:
        rows = [f"  {t.topic}  [{t.schema_name}, {t.message_encoding}]  {t.count} messages"
                for t in self.topics]
        return "\n".join(rows) if rows else "  (no topics)"

    def of_kind(self, kind: str) -> list[TopicInfo]:
        return [t for t in self.topics if t.kind == kind]


def _channel_kind(schema_name: str) -> str | None:
    found = adapter_for(schema_name)
    return found[0] if found else None


def inspect_log(path: str | os.PathLike) -> LogSummary:
    """Topics of a log with their types and message counts.

    Uses the MCAP summary when present and valid; otherwise scans the file (salvaging what is
    readable) and counts.
    """
    path = resolve_log_path(path)
    with path.open("rb") as raw:
        f = BoundedFile(raw)
        summary = _summary(f) if _summary_is_sane(raw) else None
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            topics = []
            for cid, ch in sorted(summary.channels.items()):
                schema = summary.schemas.get(ch.schema_id)
                name = schema.name if schema else ""
                topics.append(TopicInfo(ch.topic, name, ch.message_encoding, counts.get(cid, 0),
                                        _channel_kind(name)))
            return LogSummary(path, tuple(topics), True)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    with path.open("rb") as f, warnings.catch_warnings(record=True) as damage:
        warnings.simplefilter("always", LogWarning)
        for rec in _salvage_records(f, path, validate_crcs=False, report=None):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
    # the read reports the damage itself; here one line says why the counts come from a scan
    warnings.warn(f"{path}: no valid summary (the file is truncated or was not closed); topics "
                  f"and counts come from a scan of its readable part"
                  + (f" ({damage[0].message})" if damage else ""), LogWarning, stacklevel=2)
    topics = []
    for cid, ch in sorted(channels.items()):
        name = schemas[ch.schema_id].name if ch.schema_id in schemas else ""
        topics.append(TopicInfo(ch.topic, name, ch.message_encoding, counts.get(cid, 0),
                                _channel_kind(name)))
    return LogSummary(path, tuple(topics), False)


MAGIC = b"\x89MCAP0\r\n"
#: footer record: opcode, length, summary start, summary offset start, summary CRC
_FOOTER = struct.Struct("<BQQQI")


def resolve_log_path(path: str | os.PathLike) -> Path:
    """The MCAP file to read: ``path`` itself, or the one ``.mcap`` in a rosbag2 bag folder.

    A missing path, an empty or too-short file, or one without the MCAP magic is a
    :class:`LogFormatError` that says which.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if len(files) == 1:
            path = files[0]
        elif not files:
            raise LogFormatError(f"{path}: a folder with no .mcap file in it")
        else:
            raise LogFormatError(f"{path}: a bag folder with {len(files)} .mcap files "
                                 f"({', '.join(f.name for f in files)}); give them one at a time")
    if not path.is_file():
        raise LogFormatError(f"{path}: no such file")
    with path.open("rb") as f:
        head = f.read(len(MAGIC))
    if len(head) < len(MAGIC) or head[:5] != MAGIC[:5]:
        what = "empty" if not head else ("shorter than the MCAP magic" if len(head) < len(MAGIC)
                                         else "without the MCAP magic")
        raise LogFormatError(f"{path}: not an MCAP file ({what})")
    return path


class BoundedFile:
    """A binary file whose reads never ask for more than what remains of it.

    The mcap readers trust the length fields they read: a damaged one (up to 2^64) makes them
    request that many bytes, and Python allocates before it reads. Clamped, such a read comes
    back short and the library reports the end of the file, which the salvage handles.
    """

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self._size = os.fstat(f.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        remaining = max(self._size - self._f.tell(), 0)
        return self._f.read(remaining if n is None or n < 0 or n > remaining else n)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _summary_is_sane(f: BinaryIO) -> bool:
    """Whether the footer points at a summary section that lies inside the file.

    The library seeks and allocates by the footer's offsets; a truncated file's garbage "footer"
    or a damaged length would make it read before the start or allocate gigabytes.
    """
    size = os.fstat(f.fileno()).st_size
    if size < 2 * len(MAGIC) + _FOOTER.size:
        return False
    f.seek(size - len(MAGIC) - _FOOTER.size)
    tail = f.read(_FOOTER.size + len(MAGIC))
    f.seek(0)
    if tail[-len(MAGIC):] != MAGIC:
        return False
    opcode, length, start, offset_start, _ = _FOOTER.unpack(tail[:_FOOTER.size])
    footer_at = size - len(MAGIC) - _FOOTER.size
    return (opcode == 0x02 and length == 20 and len(MAGIC) <= start <= footer_at
            and (offset_start == 0 or start <= offset_start <= footer_at))


def _summary(f: BinaryIO) -> Any:
    try:
        return make_reader(f).get_summary()
    except (McapError, EndOfFile, struct.error, ValueError, InvalidMagic, OverflowError,
            MemoryError, OSError):
        return None


#: topics of simulated or surveyed truth; never a measurement unless asked for
GROUND_TRUTH_PREFIX = "/ground_truth/"
_MEASUREMENT_KINDS = ("runway_lines",)


def select_topics(summary: LogSummary, requested: Mapping[str, str | None] | None = None,
                  required: Iterable[str] = ("imu",)) -> dict[str, str]:
    """Map event kinds to topics: as ``requested``, else the single topic of that kind.

    A kind in ``required`` that has no topic or several and no choice is a :class:`TopicError`
    listing the file's topics; a sensor kind not required with several is left out, and
    :class:`LogReader` warns about it (:func:`ambiguous_kinds`). Transforms take every TF topic. Topics
    under ``/ground_truth/`` are never chosen for a measurement kind (``runway_lines``) on their
    own: a simulated log's true lines are not a detector's.
    """
    requested = dict(requested or {})
    unknown = set(requested) - set(KINDS)
    if unknown:
        raise TopicError(f"unknown topic kind(s) {sorted(unknown)}; kinds: {', '.join(KINDS)}")
    by_name = {t.topic: t for t in summary.topics}
    chosen: dict[str, str] = {}
    for kind in KINDS:
        want = requested.get(kind)
        if want is not None:
            info = by_name.get(want)
            if info is None:
                raise TopicError(f"{summary.path}: no topic {want!r} for {kind}; topics in the "
                                 f"file:\n{summary.table()}")
            if info.kind != kind:
                raise TopicError(f"{summary.path}: topic {want!r} is {info.schema_name}, not a "
                                 f"{kind} message type; topics in the file:\n{summary.table()}")
            chosen[kind] = want
            continue
        candidates = [t for t in summary.of_kind(kind) if t.count > 0 or not summary.has_summary]
        if kind in _MEASUREMENT_KINDS:
            candidates = [t for t in candidates if not t.topic.startswith(GROUND_TRUTH_PREFIX)]
        if kind == "transform":
            continue  # all TF topics, below
        if len(candidates) == 1:
            chosen[kind] = candidates[0].topic
        elif len(candidates) > 1:
            if kind in required:
                names = ", ".join(t.topic for t in candidates)
                raise TopicError(f"{summary.path}: several {kind} topics ({names}); name one; "
                                 f"topics in the file:\n{summary.table()}")
        elif kind in required:
            raise TopicError(f"{summary.path}: no {kind} topic; topics in the file:\n"
                             f"{summary.table()}")
    return chosen


def ambiguous_kinds(summary: LogSummary, chosen: Mapping[str, str]) -> dict[str, list[str]]:
    """Sensor kinds (imu, image, camera_info, runway_lines) that were not chosen because several
    topics carry them: reading none of them silently would lose a whole stream."""
    out = {}
    for kind in ("imu", "image", "camera_info", "runway_lines"):
        if kind in chosen:
            continue
        names = [t.topic for t in summary.of_kind(kind) if (t.count > 0 or not summary.has_summary)
                 and not (kind in _MEASUREMENT_KINDS and t.topic.startswith(GROUND_TRUTH_PREFIX))]
        if len(names) > 1:
            out[kind] = names
    return out


@dataclass
class StreamStats:
    """Timing and quality of one topic's stream, in O(1) memory."""

    topic: str
    count: int = 0
    dropped_nonfinite: int = 0
    dropped_backwards: int = 0
    dropped_duplicate: int = 0
    dropped_late: int = 0  # arrived later than the reorder window allows
    decode_errors: int = 0
    gaps: int = 0
    max_gap: float = 0.0
    first_stamp: float = math.nan
    last_stamp: float = math.nan
    _n_int: int = 0
    _mean: float = 0.0
    _m2: float = 0.0
    _startup: list[float] = field(default_factory=list)
    _nominal: float = math.nan

    def add_interval(self, dt: float) -> None:
        self._n_int += 1
        delta = dt - self._mean
        self._mean += delta / self._n_int
        self._m2 += delta * (dt - self._mean)
        if math.isnan(self._nominal):
            self._startup.append(dt)
            if len(self._startup) == 50:
                self._nominal = float(np.median(self._startup))
                self._startup.clear()
            return
        if dt > 3.0 * self._nominal:
            self.gaps += 1
        self.max_gap = max(self.max_gap, dt)

    @property
    def nominal_interval(self) -> float:
        return self._nominal if not math.isnan(self._nominal) else (
            float(np.median(self._startup)) if self._startup else math.nan)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.nominal_interval if self.nominal_interval > 0 else math.nan

    @property
    def jitter(self) -> float:
        """Standard deviation of the sample interval, seconds."""
        return math.sqrt(self._m2 / (self._n_int - 1)) if self._n_int > 1 else math.nan

    def describe(self) -> str:
        parts = [f"{self.topic}: {self.count} events"]
        if not math.isnan(self.rate_hz):
            parts.append(f"{self.rate_hz:.2f} Hz, jitter {self.jitter * 1e3:.3f} ms")
        for name in ("gaps", "dropped_nonfinite", "dropped_backwards", "dropped_duplicate",
                     "dropped_late", "decode_errors"):
            value = getattr(self, name)
            if value:
                parts.append(f"{name.replace('_', ' ')} {value}")
        if self.gaps:
            parts.append(f"longest gap {self.max_gap:.3f} s")
        return ", ".join(parts)


@dataclass
class ReadReport:
    """How a read went: completeness, bytes, per-topic statistics, warnings."""

    path: Path
    file_size: int
    bytes_read: int = 0
    complete: bool = False
    messages: int = 0
    streams: dict[str, StreamStats] = field(default_factory=dict)
    skipped_channels: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def warn(self, message: str) -> None:
        self.warnings.append(message)
        warnings.warn(message, LogWarning, stacklevel=3)


def _salvage_records(f: BinaryIO, path: Path, validate_crcs: bool,
                     report: ReadReport | None) -> Iterator[Any]:
    """Records of the file in order, chunks broken up one by one so that a damaged chunk is
    skipped and a truncated file ends the read with a warning instead of an exception."""
    def warn(msg: str) -> None:
        if report is not None:
            report.warn(msg)
        else:
            warnings.warn(msg, LogWarning, stacklevel=3)

    f = f if isinstance(f, BoundedFile) else BoundedFile(f)
    reader = StreamReader(f, emit_chunks=True, validate_crcs=validate_crcs)
    records = reader.records
    size = os.fstat(f.fileno()).st_size
    while True:
        try:
            rec = next(records)
        except StopIteration:
            if report is not None:
                report.complete = True
            return
        except InvalidMagic as exc:
            if f.tell() <= 8:
                raise LogFormatError(f"{path}: not an MCAP file (bad magic)") from exc
            warn(f"{path}: the closing magic is damaged after {f.tell()} of {size} bytes; all "
                 "records before it were read")
            return
        except CRCValidationError as exc:
            warn(f"{path}: {exc}; the data read so far may be damaged")
            return
        except (EndOfFile, struct.error, McapError, ValueError, MemoryError, OverflowError) as exc:
            warn(f"{path}: log truncated or damaged at byte {f.tell()} of {size} "
                 f"({type(exc).__name__}: {exc}); the records before it were read, anything "
                 "after it is lost")
            return
        if report is not None:
            report.bytes_read = f.tell()
        if isinstance(rec, Chunk):
            try:
                inner = breakup_chunk(rec, validate_crc=validate_crcs)
            except CRCValidationError:
                warn(f"{path}: chunk at byte {f.tell()} failed its CRC; skipped its messages "
                     f"({rec.message_start_time * 1e-9:.3f}-{rec.message_end_time * 1e-9:.3f} s "
                     "log time)")
                continue
            except Exception as exc:  # decompression libraries raise their own types
                warn(f"{path}: chunk at byte {f.tell()} does not decompress ({exc}); skipped "
                     f"its messages ({rec.message_start_time * 1e-9:.3f}-"
                     f"{rec.message_end_time * 1e-9:.3f} s log time)")
                continue
            yield from inner
        elif isinstance(rec, DataEnd | Footer):
            continue
        else:
            yield rec


class LogReader:
    """Time-ordered typed events of the chosen topics of an MCAP log.

    Parameters
    ----------
    path
        The ``.mcap`` file (a rosbag2 directory's ``.mcap`` or a Foxglove log).
    topics
        Topic per event kind (``imu``, ``image``, ``camera_info``, ``transform``, ``pose``,
        ``runway_lines``); kinds not given are found by message type.
    required
        Kinds that must be present.
    reorder_window
        Seconds of sensor time events may arrive out of order in the file; later arrivals are
        dropped and counted as late.
    validate_crcs
        Check chunk and data-section CRCs.
    """

    def __init__(self, path: str | os.PathLike, topics: Mapping[str, str | None] | None = None,
                 required: Iterable[str] = ("imu",), reorder_window: float = 1.0,
                 validate_crcs: bool = True) -> None:
        self.path = resolve_log_path(path)
        if not reorder_window >= 0:
            raise ValueError("reorder_window must be >= 0")
        self.summary = inspect_log(self.path)
        self.selection = select_topics(self.summary, topics, tuple(required))
        self.tf_topics = ({topics["transform"]} if topics and topics.get("transform") else
                          {t.topic for t in self.summary.of_kind("transform")})
        self.reorder_window = reorder_window
        self.validate_crcs = validate_crcs
        self.report = ReadReport(self.path, self.path.stat().st_size)
        for kind, names in ambiguous_kinds(self.summary, self.selection).items():
            self.report.warn(f"{self.path}: several {kind} topics ({', '.join(names)}): none read; "
                             f"choose one (topics={{'{kind}': ...}}, --topic {kind}=TOPIC)")

    @property
    def wanted_topics(self) -> set[str]:
        return set(self.selection.values()) | self.tf_topics

    def __iter__(self) -> Iterator[Event]:
        return self.events()

    def events(self) -> Iterator[Event]:
        report = self.report = ReadReport(self.path, self.path.stat().st_size)
        wanted = self.wanted_topics
        for topic in wanted:
            report.streams[topic] = StreamStats(topic)
        factories = make_factories()
        schemas: dict[int, Schema] = {}
        decoders: dict[int, Any] = {}  # channel id -> (topic, decode, adapter) or None (skip)
        heap: list[tuple[float, int, Event]] = []
        seq = 0
        newest = -math.inf
        emitted = -math.inf
        last: dict[str, float] = {}
        window = self.reorder_window

        def emit(event: Event) -> Event | None:
            nonlocal emitted
            stats = report.streams[event.topic]
            prev = last.get(event.topic)
            static = type(event) is TransformEvent and event.static
            if event.stamp < emitted and not static:
                stats.dropped_late += 1
                if stats.dropped_late <= 3:
                    report.warn(f"{event.topic}: event at t = {event.stamp:.6f} arrived more than "
                                f"{window} s (the reorder window) after later events; dropped")
                return None
            if prev is not None and not static:
                if event.stamp < prev:
                    stats.dropped_backwards += 1
                    if stats.dropped_backwards <= 3:
                        report.warn(f"{event.topic}: stamp went backwards from {prev:.6f} to "
                                    f"{event.stamp:.6f} s; sample dropped")
                    return None
                if event.stamp == prev:
                    if event.topic not in self.tf_topics:  # one TF message holds many frames
                        stats.dropped_duplicate += 1
                        if stats.dropped_duplicate <= 3:
                            report.warn(f"{event.topic}: duplicate stamp {event.stamp:.6f} s; "
                                        "sample dropped")
                        return None
                else:
                    stats.add_interval(event.stamp - prev)
            if math.isnan(stats.first_stamp):
                stats.first_stamp = event.stamp
            stats.last_stamp = event.stamp
            stats.count += 1
            last[event.topic] = event.stamp
            emitted = max(emitted, event.stamp)
            return event

        with self.path.open("rb") as f:
            for rec in _salvage_records(f, self.path, self.validate_crcs, report):
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                    continue
                if isinstance(rec, Channel):
                    if rec.id not in decoders:
                        decoders[rec.id] = self._decoder(rec, schemas, factories, wanted)
                    continue
                if not isinstance(rec, Message):
                    continue
                entry = decoders.get(rec.channel_id)
                if entry is None:
                    continue
                topic, decode, adapt = entry
                report.messages += 1
                stats = report.streams[topic]
                try:
                    out = adapt(decode(rec.data), topic)
                except NonFiniteSample as exc:
                    stats.dropped_nonfinite += 1
                    if stats.dropped_nonfinite <= 3:
                        report.warn(f"{topic}: {exc}; dropped")
                    continue
                except InvalidCalibration as exc:  # decoded, but no camera can be made of it
                    stats.decode_errors += 1
                    if stats.decode_errors <= 3:
                        report.warn(f"{topic}: calibration at log time {rec.log_time * 1e-9:.6f} s "
                                    f"is unusable ({exc}); dropped")
                    continue
                except Exception as exc:  # one damaged message must not end the read
                    stats.decode_errors += 1
                    if stats.decode_errors <= 3:
                        report.warn(f"{topic}: message at log time {rec.log_time * 1e-9:.6f} s "
                                    f"does not decode ({type(exc).__name__}: {exc}); dropped")
                    continue
                for event in out if type(out) is list else (out,):
                    if type(event) is TransformEvent and event.static:
                        # static transforms hold for all time: deliver at once
                        got = emit(event)
                        if got is not None:
                            yield got
                        continue
                    heapq.heappush(heap, (event.stamp, seq, event))
                    seq += 1
                    newest = max(newest, event.stamp)
                    while heap and heap[0][0] <= newest - window:
                        got = emit(heapq.heappop(heap)[2])
                        if got is not None:
                            yield got
        while heap:
            got = emit(heapq.heappop(heap)[2])
            if got is not None:
                yield got
        if not report.complete:
            reached = "; ".join(f"{s.topic} up to t = {s.last_stamp:.6f} s"
                                for s in report.streams.values() if s.count)
            report.warn(f"{self.path}: the read stopped before the end of the file: "
                        f"{report.bytes_read} of {report.file_size} bytes, {report.messages} "
                        f"messages of the chosen topics ({reached or 'none delivered'})")

    def _decoder(self, channel: Channel, schemas: dict[int, Schema], factories: list,
                 wanted: set[str]) -> tuple | None:
        if channel.topic not in wanted:
            return None
        schema = schemas.get(channel.schema_id)
        name = schema.name if schema is not None else "(no schema)"
        found = adapter_for(name)
        if found is None:
            self.report.skipped_channels[channel.topic] = f"{name} is not a type we read"
            return None
        error = "no decoder for this encoding"
        for factory in factories:
            try:
                decode = factory.decoder_for(channel.message_encoding, schema)
            except Exception as exc:  # a schema that does not parse
                error = f"{type(exc).__name__}: {exc}"
                decode = None
            if decode is not None:
                return channel.topic, decode, found[1]
        self.report.skipped_channels[channel.topic] = error
        self.report.warn(f"{self.path}: channel {channel.topic!r} ({name}, "
                         f"{channel.message_encoding}) skipped: its schema cannot be decoded "
                         f"({error})")
        return None
