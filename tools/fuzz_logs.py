"""Fuzz the log reader with damaged MCAP files: only project errors, bounded memory.

    python -m tools.fuzz_logs [--mutants 1000] [--seed 0]

Writes a few small intact logs (zstd chunks with CRCs; uncompressed chunks without CRCs, as
rosbag2 writes them; a Foxglove-style log with images, calibration and transforms), then
mutates them with a fixed seed: byte flips, truncations, zeroed, duplicated and removed ranges,
damaged magic, and record length fields set to 2^63 and to just under 4 GiB. Each mutant is read
as a user would (``inspect_log``, then ``LogReader(path, required=())`` to the end) under
``tracemalloc``. A mutant fails when the read raises anything but a :class:`data.errors.LogError`
or allocates more than the intact log's read plus four times the file's size. Prints a table per
mutation and exits non-zero on any failure.
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import traceback
import tracemalloc
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from data.errors import LogError
from data.mcap_reader import MAGIC, LogReader, inspect_log
from data.mcap_writer import LogWriter

#: logs whose chunks carry CRCs: a silent change of their events is a failure (in the others,
#: a flipped payload byte cannot be detected by any reader)
CRC_PROTECTED = ("zstd", "camera")
#: memory a mutant's read may use beyond the intact log's, in multiples of the file's size
MEMORY_FACTOR = 4.0


def _base_logs(folder: Path) -> dict[str, Path]:
    """Small intact logs of the kinds the product reads."""
    rng = np.random.default_rng(0)
    logs = {}
    for name, compression in (("zstd", "zstd"), ("none", "none")):
        path = folder / f"{name}.mcap"
        with LogWriter(path, chunk_size=8 * 1024, compression=compression) as log:
            for k in range(300):
                log.imu("/imu", 100.0 + 0.005 * k, "imu_link", rng.normal(size=3),
                        rng.normal(size=3))
        logs[name] = path
    if "none" in logs:  # rosbag2 leaves chunk CRCs 0: damage inside is found only by counts
        data = bytearray(logs["none"].read_bytes())
        for pos, op, _ in top_level_records(data):
            if op == 0x06:
                struct.pack_into("<I", data, pos + 9 + 24, 0)
        logs["none"].write_bytes(bytes(data))
    path = folder / "camera.mcap"  # Foxglove protobuf images and calibration, ROS 2 IMU
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp

    png = cv2.imencode(".png", (rng.random((48, 64)) * 255).astype(np.uint8))[1].tobytes()
    with LogWriter(path, chunk_size=16 * 1024) as log:
        log.write_protobuf("/tf", FrameTransform(
            timestamp=Timestamp(seconds=100), parent_frame_id="imu_link", child_frame_id="camera",
            translation=Vector3(x=0.1), rotation=Quaternion(x=0.5, y=0.5, z=0.5, w=0.5)), 100.0)
        for k in range(40):
            t = 100.0 + 0.05 * k
            stamp = Timestamp(seconds=100, nanos=50_000_000 * k)
            log.write_protobuf("/camera/calibration", CameraCalibration(
                timestamp=stamp, frame_id="camera", width=64, height=48,
                distortion_model="plumb_bob", D=[0.0] * 5, K=[50, 0, 32, 0, 50, 24, 0, 0, 1]), t)
            log.write_protobuf("/camera/image", CompressedImage(
                timestamp=stamp, frame_id="camera", data=png, format="png"), t)
            for j in range(10):
                log.imu("/imu", t + 0.005 * j, "imu_link", rng.normal(size=3), rng.normal(size=3))
    logs["camera"] = path
    return logs


def top_level_records(data: bytes | bytearray) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the top-level records of an intact MCAP file, after the
    magic (what a mutation aims at; the tests find chunks with it too)."""
    pos, out = len(MAGIC), []
    while pos + 9 <= len(data) - len(MAGIC):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((pos, op, length))
        pos += 9 + length
    return out


def _flip(data: bytes, rng: np.random.Generator) -> bytes:
    out = bytearray(data)
    for pos in rng.integers(0, len(out), rng.integers(1, 9)):
        out[pos] ^= int(rng.integers(1, 256))
    return bytes(out)


def _truncate(data: bytes, rng: np.random.Generator) -> bytes:
    return data[: int(rng.integers(0, len(data)))]


def _zero_block(data: bytes, rng: np.random.Generator) -> bytes:
    start = int(rng.integers(0, len(data)))
    n = int(rng.integers(1, 4096))
    return data[:start] + bytes(min(n, len(data) - start)) + data[start + n:]


def _duplicate_range(data: bytes, rng: np.random.Generator) -> bytes:
    start = int(rng.integers(0, len(data)))
    end = min(len(data), start + int(rng.integers(1, 8192)))
    return data[:end] + data[start:end] + data[end:]


def _remove_range(data: bytes, rng: np.random.Generator) -> bytes:
    start = int(rng.integers(0, len(data)))
    return data[:start] + data[start + int(rng.integers(1, 8192)):]


def _damage_magic(data: bytes, rng: np.random.Generator) -> bytes:
    out = bytearray(data)
    at = 0 if rng.random() < 0.5 else len(out) - len(MAGIC)
    out[at + int(rng.integers(0, len(MAGIC)))] ^= 0x20
    return bytes(out)


def _length_field(value: Callable[[np.random.Generator], int]) -> Callable:
    def mutate(data: bytes, rng: np.random.Generator) -> bytes:
        records = top_level_records(data)
        pos = records[int(rng.integers(0, len(records)))][0]
        out = bytearray(data)
        struct.pack_into("<Q", out, pos + 1, value(rng))
        return bytes(out)
    return mutate


MUTATIONS: dict[str, Callable[[bytes, np.random.Generator], bytes]] = {
    "byte flips": _flip,
    "truncation": _truncate,
    "zeroed block": _zero_block,
    "duplicated range": _duplicate_range,
    "removed range": _remove_range,
    "damaged magic": _damage_magic,
    "record length 2^63": _length_field(lambda rng: 2**63 + int(rng.integers(0, 1000))),
    "record length ~4 GiB": _length_field(lambda rng: 2**32 - int(rng.integers(1, 1000))),
}


@dataclass
class Outcome:
    mutants: int = 0
    read_whole: int = 0  # read with no warning
    salvaged: int = 0  # warnings: something lost or damaged, said so
    refused: int = 0  # a LogError naming the problem
    silent_changes: int = 0  # read with no warning, yet the events differ from the intact log's
    failures: list[str] = field(default_factory=list)
    worst_memory: float = 0.0  # peak beyond the intact read, in file sizes


def _signature(event: object) -> int:
    """A hash of what an event delivers (its fields, arrays by value)."""
    values = []
    for name in event.__slots__:
        value = getattr(event, name)
        values.append(value.tobytes() if isinstance(value, np.ndarray) else
                      bytes(value) if isinstance(value, bytes | memoryview) else repr(value))
    return hash(tuple(values))


def _read(path: Path) -> tuple[str, int, set[int]]:
    """Read as a user does; returns (what happened, peak bytes allocated, the events' hashes)."""
    delivered: set[int] = set()
    tracemalloc.start()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                inspect_log(path)
                for event in LogReader(path, required=()):
                    delivered.add(_signature(event))
                what = "salvaged" if caught else "read_whole"
            except LogError:
                what = "refused"
        return what, tracemalloc.get_traced_memory()[1], delivered
    finally:
        tracemalloc.stop()


def _warm_up(folder: Path, intact: dict, seed: int) -> None:
    """Read a few mutants of every kind unmeasured: the first damaged read imports modules
    (numpy.ma and the like) whose allocation is not the read's."""
    rng = np.random.default_rng([seed, 1])
    path = folder / "warm-up.mcap"
    for data, *_ in intact.values():
        for mutate in MUTATIONS.values():
            for _ in range(3):
                path.write_bytes(mutate(data, rng))
                try:
                    _read(path)
                except Exception:  # the measured run reports it
                    pass
    path.unlink()


def fuzz(mutants: int, seed: int) -> tuple[str, bool]:
    """Run ``mutants`` mutants; returns the table and whether every one passed."""
    rng = np.random.default_rng(seed)
    outcomes = {name: Outcome() for name in MUTATIONS}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        logs = _base_logs(folder)
        intact = {name: (path.read_bytes(), *_read(path)[1:]) for name, path in logs.items()}
        _warm_up(folder, intact, seed)
        names = list(MUTATIONS)
        for i in range(mutants):
            kind = names[i % len(names)]
            base = list(intact)[int(rng.integers(0, len(intact)))]
            data, base_peak, base_events = intact[base]
            mutant = MUTATIONS[kind](data, rng)
            path = folder / f"mutant-{i}.mcap"
            path.write_bytes(mutant)
            outcome = outcomes[kind]
            outcome.mutants += 1
            try:
                what, peak, events = _read(path)
            except Exception:  # what the fuzz is for: anything that is not a LogError
                outcome.failures.append(f"mutant {i} ({kind} of {base}): "
                                        + traceback.format_exc(limit=3))
                path.unlink()
                continue
            if peak - base_peak > MEMORY_FACTOR * len(mutant):
                # read again: a one-time cost of the process (a lazy import, a cache filled on
                # first use) is not the read's, an allocation that the file causes repeats
                peak = _read(path)[1]
            setattr(outcome, what, getattr(outcome, what) + 1)
            if what == "read_whole" and events != base_events:
                outcome.silent_changes += 1
                if base in CRC_PROTECTED:
                    outcome.failures.append(f"mutant {i} ({kind} of {base}): read without a "
                                            "warning, but its events differ from the intact log's")
            path.unlink()
            excess = max(peak - base_peak, 0) / max(len(mutant), 1)
            outcome.worst_memory = max(outcome.worst_memory, excess)
            if excess > MEMORY_FACTOR:
                outcome.failures.append(f"mutant {i} ({kind} of {base}): allocated "
                                        f"{peak - base_peak} bytes beyond the intact read for a "
                                        f"{len(mutant)}-byte file")
    rows = ["| mutation | mutants | read whole, no warning | of which events changed | salvaged, "
            "with warnings | refused (LogError) | failures | worst extra memory (file sizes) |",
            "|---|---|---|---|---|---|---|---|"]
    for name, o in outcomes.items():
        rows.append(f"| {name} | {o.mutants} | {o.read_whole} | {o.silent_changes} | "
                    f"{o.salvaged} | {o.refused} | {len(o.failures)} | {o.worst_memory:.2f} |")
    failures = [f for o in outcomes.values() for f in o.failures]
    text = "\n".join(rows)
    if failures:
        text += "\n\nFailures:\n" + "\n".join(failures[:20])
    return text, not failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.fuzz_logs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mutants", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    text, ok = fuzz(args.mutants, args.seed)
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
