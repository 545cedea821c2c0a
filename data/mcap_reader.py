"""Read synchronized sensor logs from MCAP files as one time-ordered stream of typed events.

``LogReader(path)`` inspects the log (topics, types, counts), picks the topics by message type
(or as named), then iterates :mod:`data.events` in order of *sensor* time (``header.stamp``),
through a bounded reorder buffer so memory does not grow with the log. ``path`` is one ``.mcap``
file or a rosbag2 bag folder, whose files are read in order as one log.

Time stamps are checked per topic, in file order, before the reorder buffer (which is there for
the interleaving *between* topics): an unset (zero) stamp is replaced by the message's log time;
a stamp that goes backwards or repeats is dropped; a lone stamp more than the reorder window
ahead of everything else, whose topic then comes back in line, is dropped as stray. Gaps and
rate jitter (:class:`StreamStats`) are measured from the first interval, jitter without the gaps.
Each of these gets a :class:`LogWarning` naming the topic and the stamp.

Damaged files are read as far as they are intact (the non-seeking ``StreamReader`` needs no
summary). A chunk whose CRC or decompression fails is skipped; a damaged record inside a chunk
keeps the records before it; a damaged record between chunks ends the read, unless the summary's
chunk index survives, in which case the read resumes at the next chunk. Messages the summary
counts but the read did not deliver are reported as lost, which catches damage in files without
chunk CRCs (rosbag2's writer leaves them 0). A read that loses anything is never silent: the
report's ``complete`` is False and a warning says what was lost.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import os
import re
import struct
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream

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


MAGIC = b"\x89MCAP0\r\n"
#: footer record: opcode, length, summary start, summary offset start, summary CRC
_FOOTER = struct.Struct("<BQQQI")
#: a message record's fixed fields: channel id, sequence, log time, publish time
_MESSAGE_HEADER_SIZE = 2 + 4 + 8 + 8
#: errors the mcap library raises for a damaged record (beside its own McapError)
_DAMAGE = (McapError, struct.error, ValueError, MemoryError, OverflowError)


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def log_files(path: str | os.PathLike) -> tuple[Path, ...]:
    """The MCAP files of a log: ``path`` itself, or a rosbag2 bag folder's ``.mcap`` files in
    the order rosbag2 splits them (``bag_0.mcap``, ``bag_1.mcap``, ... ``bag_10.mcap``).

    A missing path, a folder without ``.mcap`` files, or a file that is empty, shorter than the
    MCAP magic or without it is a :class:`LogFormatError` that says which.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"), key=_natural_key)
        if not files:
            raise LogFormatError(f"{path}: a folder with no .mcap file in it")
    elif path.is_file():
        files = [path]
    else:
        raise LogFormatError(f"{path}: no such file or folder")
    for file in files:
        _check_magic(file)
    return tuple(files)


def resolve_log_path(path: str | os.PathLike) -> Path:
    """``path`` checked to be a log (an MCAP file or a bag folder of them, :func:`log_files`)."""
    log_files(path)
    return Path(path)


def _check_magic(path: Path) -> None:
    with path.open("rb") as f:
        head = f.read(len(MAGIC))
    if len(head) < len(MAGIC) or head[:5] != MAGIC[:5]:
        what = "empty" if not head else ("shorter than the MCAP magic" if len(head) < len(MAGIC)
                                         else "without the MCAP magic")
        raise LogFormatError(f"{path}: not an MCAP file ({what})")


class BoundedFile:
    """A binary file whose reads never ask for more than what remains of it.

    The mcap readers trust the length fields they read: a damaged one (up to 2^64) makes them
    request that many bytes, and Python allocates before it reads. Clamped, such a read comes
    back short and the library reports the end of the file, which the salvage handles.
    """

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.size = os.fstat(f.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        remaining = max(self.size - self._f.tell(), 0)
        return self._f.read(remaining if n is None or n < 0 or n > remaining else n)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _detail(exc: BaseException) -> str:
    """What a library exception says about the damage, never an empty ``(EndOfFile: )``."""
    if isinstance(exc, EndOfFile | struct.error):  # struct: a short read of a fixed field
        return "the file ends inside the record"
    if isinstance(exc, MemoryError | OverflowError):
        return "a length field larger than the file"
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _read_summary(raw: BinaryIO) -> tuple[Any | None, str]:
    """The file's summary section, or None and why there is none to use.

    The footer's offsets are checked before the library follows them: a truncated file's garbage
    "footer" or a damaged offset would make it seek before the start or allocate gigabytes.
    """
    f = BoundedFile(raw)
    footer_at = f.size - len(MAGIC) - _FOOTER.size
    if footer_at < len(MAGIC):
        return None, "no footer: the file is truncated or was not closed"
    f.seek(footer_at)
    tail = f.read(_FOOTER.size + len(MAGIC))
    f.seek(0)
    if tail[-len(MAGIC):] != MAGIC:
        return None, "no footer: the file is truncated or was not closed"
    opcode, length, start, offset_start, _ = _FOOTER.unpack(tail[:_FOOTER.size])
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
        return None, "its footer is damaged"
    if start == 0:
        return None, "it has no summary section (its writer left it out)"
    if not (len(MAGIC) <= start <= footer_at
            and (offset_start == 0 or start <= offset_start <= footer_at)):
        return None, "its footer's summary offsets lie outside the file"
    try:
        summary = make_reader(f).get_summary()
    except (*_DAMAGE, OSError) as exc:
        return None, f"its summary section is damaged ({_detail(exc)})"
    finally:
        f.seek(0)
    if summary is None:
        return None, "it has no summary section"
    if summary.statistics is None:
        return summary, "its summary has no message counts"
    return summary, ""


def inspect_log(path: str | os.PathLike) -> LogSummary:
    """Topics of a log with their types and message counts (summed over a bag's files).

    Uses the MCAP summary when present and valid; otherwise scans the file (salvaging what is
    readable) and counts, with a warning that says why.
    """
    return inspect_files(path).summary


@dataclass(frozen=True)
class Inspection:
    """What :func:`inspect_files` found of a log: its topics, and each file's summary section
    (None where there is none to use), whose chunk index the read resumes by past damage."""

    summary: LogSummary
    sections: dict[Path, Any | None]


def inspect_files(path: str | os.PathLike) -> Inspection:
    """:func:`inspect_log` with each file's summary section, for a caller that chooses its
    topics from the summary before it reads: :class:`LogReader` takes it instead of inspecting
    the log again (a scan, where a file has no summary to use)."""
    return Inspection(*_inspect(log_files(path), Path(path)))


def _inspect(files: tuple[Path, ...], path: Path) -> tuple[LogSummary, dict[Path, Any | None]]:
    """:func:`inspect_log`, and each file's summary section (None where there is none to use),
    which the read then needs for its chunk index."""
    parts, sections = [], {}
    for file in files:
        with file.open("rb") as raw:
            sections[file], why = _read_summary(raw)
        parts.append(_file_topics(file, sections[file], why))
    if len(parts) == 1:
        return parts[0], sections
    merged: dict[str, TopicInfo] = {}
    for part in parts:
        for t in part.topics:
            seen = merged.get(t.topic)
            merged[t.topic] = t if seen is None else dataclasses.replace(
                seen, count=seen.count + t.count)
    return LogSummary(path, tuple(merged.values()), all(p.has_summary for p in parts)), sections


def _file_topics(path: Path, summary: Any | None, why: str) -> LogSummary:
    """One file's topics: from its summary's statistics, else from a scan."""
    if summary is not None and not why:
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
    damage: list[str] = []
    with path.open("rb") as f:
        stream = _RecordStream(f, path, validate_crcs=False, warn=damage.append)
        for rec in stream:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
    # the read reports the damage itself; here one line says why the counts come from a scan
    note = f" ({damage[0].removeprefix(f'{path}: ')})" if damage else ""
    warnings.warn(f"{path}: no summary to use ({why}); topics and counts come from a scan of "
                  f"{'the file' if stream.complete else 'its readable part'}{note}",
                  LogWarning, stacklevel=3)
    topics = []
    for cid, ch in sorted(channels.items()):
        name = schemas[ch.schema_id].name if ch.schema_id in schemas else ""
        topics.append(TopicInfo(ch.topic, name, ch.message_encoding, counts.get(cid, 0),
                                _channel_kind(name)))
    return LogSummary(path, tuple(topics), False)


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


class _RecordStream:
    """The records of one MCAP file in order, read past damage as far as the file allows.

    Chunks are broken up one at a time: a chunk that fails its CRC or does not decompress is
    skipped, a damaged record inside a chunk keeps the records before it. A damaged record
    between chunks ends the read, unless ``summary`` (the file's, when it survives) has a chunk
    index: the read then resumes at the next chunk. The summary's schemas and channels come
    first, so that a lost chunk does not take the definitions of later messages with it. After
    the iteration ``complete`` says whether the data section was read to its end and
    ``bytes_read`` where the last intact record ended.
    """

    def __init__(self, f: BinaryIO, path: Path, validate_crcs: bool,
                 warn: Callable[[str], None], summary: Any | None = None) -> None:
        self._f = f if isinstance(f, BoundedFile) else BoundedFile(f)
        self.path = path
        self.validate_crcs = validate_crcs
        self._warn = warn
        self._summary = summary
        self._chunk_starts = sorted({ci.chunk_start_offset for ci in summary.chunk_indexes}
                                    ) if summary is not None else []
        self.size = self._f.size
        self.complete = False
        self.bytes_read = 0

    def _reader(self, skip_magic: bool) -> Iterator[Any]:
        return _LinearReader(self._f, skip_magic=skip_magic, emit_chunks=True,
                             validate_crcs=self.validate_crcs).records

    def __iter__(self) -> Iterator[Any]:
        f, size = self._f, self.size
        records = self._reader(skip_magic=False)
        if self._summary is not None:
            # the channels' definitions first: they live in the first chunk that uses them,
            # and a damaged chunk must not take every later message of the channel with it
            yield from self._summary.schemas.values()
            yield from self._summary.channels.values()
        data_end = False
        while True:
            start = f.tell()
            try:
                rec = next(records)
            except StopIteration:
                self.complete = True
                return
            except InvalidMagic as exc:
                if start < len(MAGIC):
                    raise LogFormatError(f"{self.path}: not an MCAP file (bad magic)") from exc
                self.complete = data_end
                self._warn(f"{self.path}: the closing magic is damaged (byte {start}); "
                           + ("every message was read" if data_end else
                              "the records before it were read"))
                return
            except CRCValidationError as exc:  # the data section's CRC, checked at DataEnd
                self.complete = True
                self._warn(f"{self.path}: the data section fails its CRC ({exc}): the messages "
                           "were all read but some may be damaged")
                return
            except _DAMAGE as exc:
                start = max(start, len(MAGIC))  # the first step reads the magic too
                if data_end:  # DataEnd proves the data section complete
                    self.complete = True
                    self._warn(f"{self.path}: " + (
                        "the file ends right after its data section (DataEnd): its summary and "
                        "footer are missing" if start == size else
                        f"the summary or footer after the data section is damaged (byte {start} "
                        f"of {size}: {_detail(exc)})") + "; every message was read")
                    return
                resume = next((c for c in self._chunk_starts if c > start), None)
                if resume is None:
                    self._warn(f"{self.path}: log truncated or damaged at byte {start} of {size} "
                               f"({_detail(exc)}); the records before it were read, the rest of "
                               "the file is lost")
                    return
                self._warn(f"{self.path}: damaged record at byte {start} of {size} "
                           f"({_detail(exc)}); the read resumes at the next chunk (byte "
                           f"{resume}): bytes {start}-{resume} are lost")
                f.seek(resume)
                records = self._reader(skip_magic=True)
                continue
            self.bytes_read = f.tell()
            if isinstance(rec, Chunk):
                yield from self._chunk(rec, start)
            elif isinstance(rec, DataEnd):
                data_end = True
            elif not isinstance(rec, Footer | _Skipped):
                yield rec

    def _chunk(self, chunk: Chunk, start: int) -> list[Any]:
        span = (f"{chunk.message_start_time * 1e-9:.3f}-{chunk.message_end_time * 1e-9:.3f} s "
                "log time")
        what = f"the chunk at byte {start}"
        if chunk.compression and chunk.uncompressed_size > _MAX_UNCOMPRESSED * max(
                len(chunk.data), 1):
            self._warn(f"{self.path}: {what} claims {chunk.uncompressed_size} bytes uncompressed "
                       f"from {len(chunk.data)}: damaged; its messages ({span}) are skipped")
            return []
        try:
            if chunk.compression == "zstd" and zstandard.frame_content_size(
                    chunk.data) not in (-1, chunk.uncompressed_size):
                raise McapError("the zstd frame's size disagrees with the chunk's")
            stream, length = get_chunk_data_stream(chunk, validate_crc=self.validate_crcs)
        except CRCValidationError:
            self._warn(f"{self.path}: {what} fails its CRC; its messages ({span}) are skipped")
            return []
        except Exception as exc:  # decompression libraries raise their own types
            self._warn(f"{self.path}: {what} ({chunk.compression}) does not decompress "
                       f"({_detail(exc)}); its messages ({span}) are skipped")
            return []
        records, exc = _chunk_records(stream, length)
        if exc is not None:
            self._warn(f"{self.path}: a damaged record inside {what} ({_detail(exc)}): the "
                       f"{len(records)} records before it were read, the rest of the chunk "
                       f"({span}) is lost")
        return records


#: records a linear read never uses: indexes for seeking, attachments
_SKIPPED = frozenset({Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
                      Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET, Opcode.ATTACHMENT})


@dataclass(frozen=True)
class _Skipped:
    """A record read past (still yielded, so that each record is one step of the read)."""

    opcode: int


class _LinearReader(StreamReader):
    """``StreamReader`` that reads past the records a linear read has no use for instead of
    parsing them: a message index holds a Python tuple per 16 bytes of file, so a damaged one
    spanning the file would cost several times its size (``tools.fuzz_logs``). The bytes are
    still read, in pieces, for the data section's CRC."""

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode not in _SKIPPED:
            return super()._read_record(opcode, length)
        remaining = length
        while remaining > 0:
            remaining -= len(self._stream.read(min(remaining, 1 << 16)))
        return _Skipped(opcode)


#: the largest compression ratio a chunk may claim (zstd reaches ~1000 on constant data)
_MAX_UNCOMPRESSED = 4096


def _chunk_records(stream: ReadDataStream, length: int) -> tuple[list[Any], Exception | None]:
    """The records of a chunk's data up to the first damaged one, and the error that ended it.

    ``mcap.stream_reader.breakup_chunk`` does the same but raises, losing the records before
    the damage; and it trusts a record's length beyond the chunk's end.
    """
    records: list[Any] = []
    try:
        while stream.count < length:
            opcode = stream.read1()
            size = stream.read8()
            if size > length - stream.count:
                raise EndOfFile()
            begin = stream.count
            if opcode == Opcode.MESSAGE:
                if size < _MESSAGE_HEADER_SIZE:
                    raise McapError(f"a message record of {size} bytes")
                records.append(Message.read(stream, size))
            elif opcode == Opcode.CHANNEL:
                records.append(Channel.read(stream))
            elif opcode == Opcode.SCHEMA:
                records.append(Schema.read(stream))
            padding = size - (stream.count - begin)
            if padding < 0:
                raise McapError("a record longer than its length field")
            stream.read(padding)
    except _DAMAGE as exc:
        return records, exc
    return records, None


#: intervals that set a stream's nominal interval (their median) before gaps are judged
STARTUP_INTERVALS = 50
#: an interval longer than this many nominal intervals is a gap
GAP_FACTOR = 3.0


@dataclass
class StreamStats:
    """Timing and quality of one topic's stream, in O(1) memory.

    Intervals are judged against the nominal interval, the median of the first
    :data:`STARTUP_INTERVALS` (or of all, for a shorter stream), so the first ones are judged
    too; ``jitter`` is the standard deviation of the intervals that are not gaps.
    """

    topic: str
    count: int = 0
    received: int = 0  # messages found in the file, before decoding and checks
    unset_stamps: int = 0  # zero header stamps, replaced by the log time
    dropped_nonfinite: int = 0
    dropped_backwards: int = 0
    dropped_duplicate: int = 0
    dropped_stray: int = 0  # a lone stamp far ahead of the log
    dropped_late: int = 0  # arrived later than the reorder window allows
    decode_errors: int = 0
    gaps: int = 0
    max_gap: float = 0.0
    first_stamp: float = math.nan
    last_stamp: float = math.nan
    _n_int: int = 0
    _mean: float = 0.0
    _m2: float = 0.0
    _startup: list[tuple[float, float]] = field(default_factory=list)
    _nominal: float = math.nan

    def add_interval(self, dt: float, stamp: float) -> list[tuple[float, float]]:
        """Count the interval ``dt`` that ends at ``stamp``; returns the gaps it reveals, as
        (stamp at the gap's end, length), which may be earlier ones once the nominal is set."""
        if math.isnan(self._nominal):
            self._startup.append((dt, stamp))
            return self._settle() if len(self._startup) == STARTUP_INTERVALS else []
        return self._judge(dt, stamp)

    def finish(self) -> list[tuple[float, float]]:
        """Judge the intervals of a stream too short to have set its nominal interval."""
        return self._settle() if self._startup else []

    def _settle(self) -> list[tuple[float, float]]:
        self._nominal = float(np.median([dt for dt, _ in self._startup]))
        startup, self._startup = self._startup, []
        return [gap for dt, stamp in startup for gap in self._judge(dt, stamp)]

    def _judge(self, dt: float, stamp: float) -> list[tuple[float, float]]:
        if dt > GAP_FACTOR * self._nominal:
            self.gaps += 1
            self.max_gap = max(self.max_gap, dt)
            return [(stamp, dt)]
        self._n_int += 1
        delta = dt - self._mean
        self._mean += delta / self._n_int
        self._m2 += delta * (dt - self._mean)
        return []

    @property
    def nominal_interval(self) -> float:
        return self._nominal if not math.isnan(self._nominal) else (
            float(np.median([dt for dt, _ in self._startup])) if self._startup else math.nan)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.nominal_interval if self.nominal_interval > 0 else math.nan

    @property
    def jitter(self) -> float:
        """Standard deviation of the sample interval without the gaps, seconds."""
        return math.sqrt(self._m2 / (self._n_int - 1)) if self._n_int > 1 else math.nan

    def describe(self) -> str:
        parts = [f"{self.topic}: {self.count} events"]
        if not math.isnan(self.rate_hz):
            parts.append(f"{self.rate_hz:.2f} Hz, jitter {self.jitter * 1e3:.3f} ms")
        for name in ("gaps", "unset_stamps", "dropped_nonfinite", "dropped_backwards",
                     "dropped_duplicate", "dropped_stray", "dropped_late", "decode_errors"):
            value = getattr(self, name)
            if value:
                parts.append(f"{name.replace('_', ' ')} {value}")
        if self.gaps:
            parts.append(f"longest gap {self.max_gap:.3f} s")
        return ", ".join(parts)


@dataclass
class ReadReport:
    """How a read went: completeness, bytes, per-topic statistics, warnings.

    ``complete`` is True when every file was read to its end and nothing the summary counts
    was lost; ``lost`` has, per topic, the messages the summary counts that were not read.
    """

    path: Path
    file_size: int
    bytes_read: int = 0
    complete: bool = False
    messages: int = 0
    streams: dict[str, StreamStats] = field(default_factory=dict)
    skipped_channels: dict[str, str] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def warn(self, message: str) -> None:
        self.warnings.append(message)
        warnings.warn(message, LogWarning, stacklevel=3)

    def warn_limited(self, count: int, message: str) -> None:
        """Warn for the first three occurrences of something a stream can repeat."""
        if count <= 3:
            self.warn(message)


class _TimeOrder:
    """Events of all topics into sensor-time order, with the per-topic stamp checks.

    :meth:`add` takes events in file order and appends those ready to deliver to ``ready``
    (the caller drains it); :meth:`finish` appends the rest. See the module docstring for what
    is checked.
    """

    def __init__(self, report: ReadReport, window: float, tf_topics: set[str]) -> None:
        self.ready: list[Event] = []
        self._report = report
        self._window = window
        self._tf_topics = tf_topics
        self._heap: list[tuple[float, int, Event]] = []
        self._seq = 0
        self._newest = -math.inf
        self._emitted = -math.inf
        self._arrived: dict[str, float] = {}  # per topic, the newest stamp in file order
        self._delivered: dict[str, float] = {}
        self._held: dict[str, tuple[Event, float]] = {}  # a far-ahead stamp, what preceded it

    def add(self, event: Event, log_time: float) -> None:
        if type(event) is TransformEvent and event.static:
            self._deliver(event)  # static transforms hold for all time: at once
            return
        stats = self._report.streams[event.topic]
        if event.stamp == 0.0:
            stats.unset_stamps += 1
            self._report.warn_limited(stats.unset_stamps, (
                f"{event.topic}: header stamp unset (0) at log time {log_time:.6f} s; the log "
                "time is used"))
            event = dataclasses.replace(event, stamp=log_time)
        if self._held:
            self._settle_held(event)
        if not self._in_order(event, stats):
            return
        if event.stamp > self._newest + self._window and self._newest > -math.inf:
            self._held[event.topic] = (event, self._arrived.get(event.topic, -math.inf))
            self._arrived[event.topic] = event.stamp
            return
        self._arrived[event.topic] = event.stamp
        self._push(event)

    def finish(self) -> None:
        for topic, (held, _) in self._held.items():
            stats = self._report.streams[topic]
            stats.dropped_stray += 1
            self._report.warn(f"{topic}: its last stamp, {held.stamp:.6f} s, is "
                              f"{held.stamp - self._newest:.3f} s after every other event of "
                              "the log and nothing follows it; dropped as a stray stamp")
        self._held.clear()
        while self._heap:
            self._deliver(heapq.heappop(self._heap)[2])
        for stats in self._report.streams.values():
            self._warn_gaps(stats, stats.finish())

    def _settle_held(self, event: Event) -> None:
        """A held far-ahead stamp is confirmed by any event near it, or stray when its own
        topic comes back in line."""
        for topic, (held, before) in list(self._held.items()):
            if event.stamp >= held.stamp - self._window:
                del self._held[topic]
                self._push(held)
            elif event.topic == topic:
                del self._held[topic]
                self._arrived[topic] = before
                stats = self._report.streams[topic]
                stats.dropped_stray += 1
                self._report.warn_limited(stats.dropped_stray, (
                    f"{topic}: stamp {held.stamp:.6f} s is {held.stamp - event.stamp:.3f} s "
                    f"ahead of the stream around it (next stamp {event.stamp:.6f} s); dropped as "
                    "a stray stamp"))

    def _in_order(self, event: Event, stats: StreamStats) -> bool:
        if event.topic in self._tf_topics:  # several broadcasters interleave; one message
            return True                     # holds many frames with one stamp
        prev = self._arrived.get(event.topic)
        if prev is None or event.stamp > prev:
            return True
        if event.stamp < prev:
            stats.dropped_backwards += 1
            self._report.warn_limited(stats.dropped_backwards, (
                f"{event.topic}: stamp went backwards from {prev:.6f} to {event.stamp:.6f} s "
                "(in file order); sample dropped"))
        else:
            stats.dropped_duplicate += 1
            self._report.warn_limited(stats.dropped_duplicate, (
                f"{event.topic}: duplicate stamp {event.stamp:.6f} s; sample dropped"))
        return False

    def _push(self, event: Event) -> None:
        heap = self._heap
        heapq.heappush(heap, (event.stamp, self._seq, event))
        self._seq += 1
        if event.stamp > self._newest:
            self._newest = event.stamp
        limit = self._newest - self._window
        while heap and heap[0][0] <= limit:
            self._deliver(heapq.heappop(heap)[2])

    def _deliver(self, event: Event) -> None:
        stats = self._report.streams[event.topic]
        if not (type(event) is TransformEvent and event.static):
            if event.stamp < self._emitted:
                stats.dropped_late += 1
                self._report.warn_limited(stats.dropped_late, (
                    f"{event.topic}: event at t = {event.stamp:.6f} s arrived more than "
                    f"{self._window} s (the reorder window) after later events; dropped"))
                return
            prev = self._delivered.get(event.topic)
            if prev is not None and event.stamp > prev:
                gaps = stats.add_interval(event.stamp - prev, event.stamp)
                if gaps:
                    self._warn_gaps(stats, gaps)
            self._delivered[event.topic] = event.stamp
            self._emitted = event.stamp
        if stats.count == 0:
            stats.first_stamp = event.stamp
        stats.last_stamp = event.stamp
        stats.count += 1
        self.ready.append(event)

    def _warn_gaps(self, stats: StreamStats, gaps: list[tuple[float, float]]) -> None:
        for number, (stamp, dt) in enumerate(gaps, start=stats.gaps - len(gaps) + 1):
            self._report.warn_limited(number, (
                f"{stats.topic}: gap of {dt:.3f} s before t = {stamp:.6f} s (nominal interval "
                f"{stats.nominal_interval * 1e3:.3g} ms)"))


class LogReader:
    """Time-ordered typed events of the chosen topics of an MCAP log.

    Parameters
    ----------
    path
        The ``.mcap`` file (a rosbag2 bag's or a Foxglove log), or a rosbag2 bag folder, whose
        files are read in order as one log.
    topics
        Topic per event kind (``imu``, ``image``, ``camera_info``, ``transform``, ``pose``,
        ``runway_lines``); kinds not given are found by message type.
    required
        Kinds that must be present.
    reorder_window
        Seconds of sensor time by which events of different topics may arrive out of order in
        the file; later arrivals are dropped and counted as late.
    validate_crcs
        Check chunk and data-section CRCs.
    inspection
        The log's :func:`inspect_files`, where the caller has it already (None: the log is
        inspected here).
    """

    def __init__(self, path: str | os.PathLike, topics: Mapping[str, str | None] | None = None,
                 required: Iterable[str] = ("imu",), reorder_window: float = 1.0,
                 validate_crcs: bool = True, inspection: Inspection | None = None) -> None:
        self.path = Path(path)
        self.files = log_files(path)
        if not reorder_window >= 0:
            raise ValueError("reorder_window must be >= 0")
        if inspection is None:
            inspection = Inspection(*_inspect(self.files, self.path))
        elif set(inspection.sections) != set(self.files):
            raise ValueError(f"the inspection given is not of {self.path}'s files")
        self.summary, self._sections = inspection.summary, inspection.sections
        self.selection = select_topics(self.summary, topics, tuple(required))
        self.tf_topics = ({topics["transform"]} if topics and topics.get("transform") else
                          {t.topic for t in self.summary.of_kind("transform")})
        self.reorder_window = reorder_window
        self.validate_crcs = validate_crcs
        self.report = self._new_report()
        for kind, names in ambiguous_kinds(self.summary, self.selection).items():
            self.report.warn(f"{self.path}: several {kind} topics ({', '.join(names)}): none read; "
                             f"choose one (topics={{'{kind}': ...}}, --topic {kind}=TOPIC)")

    @property
    def wanted_topics(self) -> set[str]:
        return set(self.selection.values()) | self.tf_topics

    def _new_report(self) -> ReadReport:
        return ReadReport(self.path, sum(file.stat().st_size for file in self.files))

    def __iter__(self) -> Iterator[Event]:
        return self.events()

    def events(self) -> Iterator[Event]:
        report = self.report = self._new_report()
        for topic in self.wanted_topics:
            report.streams[topic] = StreamStats(topic)
        order = _TimeOrder(report, self.reorder_window, self.tf_topics)
        factories = make_factories()
        complete = True
        offset = 0
        for file in self.files:
            with file.open("rb") as f:
                records = _RecordStream(f, file, self.validate_crcs, report.warn,
                                        self._sections[file])
                ready = order.ready
                for event, log_time in self._file_events(records, factories):
                    order.add(event, log_time)
                    if ready:
                        yield from ready
                        ready.clear()
            complete &= records.complete
            report.bytes_read = offset + records.bytes_read
            offset += records.size
        order.finish()
        yield from order.ready
        order.ready.clear()
        report.complete = complete
        self._check_counts(report)
        if not complete:
            reached = "; ".join(f"{s.topic} up to t = {s.last_stamp:.6f} s"
                                for s in report.streams.values() if s.count)
            report.warn(f"{self.path}: the read stopped before the end of the file: "
                        f"{report.bytes_read} of {report.file_size} bytes, {report.messages} "
                        f"messages of the chosen topics ({reached or 'none delivered'})")

    def _file_events(self, records: _RecordStream, factories: list
                     ) -> Iterator[tuple[Event, float]]:
        """Decoded events of one file with their log times, in file order."""
        report = self.report
        wanted = self.wanted_topics
        schemas: dict[int, Schema] = {}
        decoders: dict[int, Any] = {}  # channel id -> (topic, decode, adapter) or None (skip)
        for rec in records:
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
            stats.received += 1
            log_time = rec.log_time * 1e-9
            try:
                out = adapt(decode(rec.data), topic)
            except NonFiniteSample as exc:
                stats.dropped_nonfinite += 1
                report.warn_limited(stats.dropped_nonfinite, f"{topic}: {exc}; dropped")
                continue
            except InvalidCalibration as exc:  # decoded, but no camera can be made of it
                stats.decode_errors += 1
                report.warn_limited(stats.decode_errors, (
                    f"{topic}: calibration at log time {log_time:.6f} s is unusable ({exc}); "
                    "dropped"))
                continue
            except Exception as exc:  # one damaged message must not end the read
                stats.decode_errors += 1
                report.warn_limited(stats.decode_errors, (
                    f"{topic}: message at log time {log_time:.6f} s does not decode "
                    f"({_detail(exc)}); dropped"))
                continue
            for event in out if type(out) is list else (out,):
                yield event, log_time

    def _check_counts(self, report: ReadReport) -> None:
        """Messages the summary counts but the read did not find are lost, even where no CRC
        or length check noticed the damage."""
        if not self.summary.has_summary:
            return
        counted = {t.topic: t.count for t in self.summary.topics}
        for topic, stats in sorted(report.streams.items()):
            missing = counted.get(topic, 0) - stats.received
            if missing > 0 and topic not in report.skipped_channels:
                report.lost[topic] = missing
                report.complete = False
                report.warn(f"{topic}: {missing} of the {counted[topic]} messages the summary "
                            f"counts were not found in the file; lost to damage")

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
