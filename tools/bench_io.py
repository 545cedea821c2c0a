"""Log I/O benchmarks: IMU decode throughput, JPEG decode rate, memory on a large log.

    python -m tools.bench_io imu [--messages 200000]
    python -m tools.bench_io jpeg [--frames 400]
    python -m tools.bench_io memory [--gigabytes 2.0]
    python -m tools.bench_io decoders [--messages 100000]
    python -m tools.bench_io chunks [--flips 40]

``imu`` times our reader (file to time-ordered ``ImuEvent``) against mcap-ros2-support's decoder
in the same run; ``jpeg`` decodes 1280x720 JPEG frames of the simulated runway to grayscale
through the reader; ``memory`` writes a raw-image log of the given size to a temporary folder
and reads it, decoding every image, in a fresh process that reports its peak RSS;
``decoders`` times the CDR decoders alone on the same in-memory messages; ``chunks`` weighs the
writer's chunk size: file size and read/write time against what one flipped byte loses.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from data.events import ImageEvent
from data.mcap_reader import LogReader
from data.mcap_writer import LogWriter


def _imu_log(path: Path, n: int) -> None:
    rng = np.random.default_rng(0)
    gyro, accel = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    with LogWriter(path) as log:
        for i in range(n):
            log.imu("/imu", 100.0 + i * 0.005, "imu_link", gyro[i], accel[i])


def imu(messages: int) -> str:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "imu.mcap"
        _imu_log(path, messages)
        best_ours = best_base = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            n = sum(1 for _ in LogReader(path))
            best_ours = min(best_ours, time.perf_counter() - t0)
            assert n == messages
            t0 = time.perf_counter()
            with path.open("rb") as fh:
                for _, _, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                        .iter_decoded_messages():
                    _ = msg.header.stamp, msg.angular_velocity, msg.linear_acceleration
            best_base = min(best_base, time.perf_counter() - t0)
    return "\n".join([
        f"| reader | IMU messages/s (best of 3, {messages} messages) | ratio |", "|---|---|---|",
        f"| runway-nav LogReader (mcap-ros2-support-fast CDR, reorder buffer, checks, ImuEvent) | "
        f"{messages / best_ours:,.0f} | {best_base / best_ours:.2f} |",
        f"| mcap make_reader + mcap-ros2-support DecoderFactory (decode only) | "
        f"{messages / best_base:,.0f} | 1.00 |"])


def jpeg(frames: int) -> str:
    """Rendered runway frames with the renderer's sensor noise (read noise σ 1.5 grey levels, a
    typical 720p JPEG) and with heavy noise (σ 4, more bytes: a worst case for libjpeg)."""
    import cv2

    from tools.sim.scenario import Scenario
    from tools.sim.simulator import simulate

    base = Scenario().replace(approach={"duration_s": 10.0})
    rows = ["| 1280x720 JPEG q 90, read from the log and decoded to grayscale | KiB/frame | "
            f"frames/s (best of 3, {frames} frames) | cv2.imdecode alone, frames/s |",
            "|---|---|---|---|"]
    for noise in (1.5, 4.0):
        sim = simulate(base.replace(render={"read_noise_dn": noise}), observe_frames=False)
        images = [sim.image(f) for f in sim.frames[:20]]
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "jpeg.mcap"
            with LogWriter(path) as log:
                for i in range(frames):
                    log.compressed_image("/camera/image/compressed", 100.0 + i * 0.05,
                                         "camera_optical", images[i % len(images)], quality=90)
                    log.imu("/imu", 100.0 + i * 0.05, "imu_link", [0, 0, 0], [0, 0, -9.8])
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                n = sum(e.gray().shape == (720, 1280)
                        for e in LogReader(path, required=("image",))
                        if isinstance(e, ImageEvent))
                best = min(best, time.perf_counter() - t0)
                assert n == frames
        encoded = [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 90])[1] for im in images]
        t0 = time.perf_counter()
        for i in range(frames):
            cv2.imdecode(encoded[i % len(encoded)], cv2.IMREAD_GRAYSCALE)
        alone = frames / (time.perf_counter() - t0)
        size = np.mean([len(e) for e in encoded]) / 1024
        rows.append(f"| rendered runway, sensor noise σ {noise:.0f} | {size:.0f} | "
                    f"{frames / best:,.0f} | {alone:,.0f} |")
    return "\n".join(rows)


_MEMORY_CHILD = """
import resource, sys, time
from data.mcap_reader import LogReader
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
n = images = 0
for e in LogReader(sys.argv[1], required=("imu", "image")):
    n += 1
    if hasattr(e, "gray"):
        images += int(e.gray().mean() >= 0)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(n, images, base / 1024, peak / 1024, time.perf_counter() - t0)
"""


def memory(gigabytes: float) -> str:
    frame = np.random.default_rng(0).integers(0, 255, (720, 1280), dtype=np.uint8)
    n_frames = int(np.ceil(gigabytes * 1e9 / frame.nbytes))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.mcap"
        t0 = time.perf_counter()
        with LogWriter(path, compression="none") as log:
            for i in range(n_frames):
                t = 100.0 + i * 0.05
                log.raw_image("/camera/image_raw", t, "camera_optical", frame)
                for k in range(10):
                    log.imu("/imu", t + k * 0.005, "imu_link", [0, 0, 0], [0, 0, -9.8])
        write_s = time.perf_counter() - t0
        size = path.stat().st_size
        out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(path)], check=True,
                             capture_output=True, text=True).stdout.split()
    n, images, base, peak, read_s = int(out[0]), int(out[1]), *map(float, out[2:])
    return (f"| {size / 1e9:.2f} GB log, {images} raw 720p mono8 frames + {n - images} IMU "
            f"messages | peak RSS {peak:.0f} MB (interpreter and imports alone: {base:.0f} MB) | "
            f"read and decoded in {read_s:.1f} s, written in {write_s:.1f} s |")


def decoders(messages: int) -> str:
    """The CDR decoders alone, on the same serialized ``sensor_msgs/Imu`` messages in memory."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
    from mcap_ros2_support_fast.decoder import DecoderFactory as FastDecoders

    from data.ros_types import msgdef, typestore

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "imu.mcap"
        _imu_log(path, messages)
        from mcap.reader import make_reader
        with path.open("rb") as fh:
            raw = [m.data for _, _, m in make_reader(fh).iter_messages()]
    schema = Schema(id=1, name="sensor_msgs/msg/Imu", encoding="ros2msg",
                    data=msgdef("sensor_msgs/msg/Imu").encode())
    store = typestore()
    cases = {
        "mcap-ros2-support-fast": FastDecoders().decoder_for("cdr", schema),
        "rosbags Typestore.deserialize_cdr": lambda b: store.deserialize_cdr(
            b, "sensor_msgs/msg/Imu"),
        "mcap-ros2-support": Ros2Decoders().decoder_for("cdr", schema),
    }
    rates = {}
    for name, decode in cases.items():
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for b in raw:
                decode(b)
            best = min(best, time.perf_counter() - t0)
        rates[name] = len(raw) / best
    base = rates["mcap-ros2-support"]
    rows = [f"| decoder (same {len(raw)} messages in memory) | messages/s (best of 3) | ratio to "
            "mcap-ros2-support |", "|---|---|---|"]
    rows += [f"| {name} | {rate:,.0f} | {rate / base:.1f} |" for name, rate in rates.items()]
    return "\n".join(rows)


def _approach_log(path: Path, seconds: float, chunk_size: int, images: list) -> None:
    """IMU at 200 Hz, and at 20 Hz the given JPEG frames with their calibration, if any."""
    from data.mcap_writer import header
    from data.ros_types import msg_class

    rng = np.random.default_rng(1)
    with LogWriter(path, chunk_size=chunk_size) as log:
        for k in range(int(seconds * 200)):
            t = 100.0 + k * 0.005
            log.imu("/imu", t, "imu_link", rng.normal(size=3), rng.normal(size=3))
            if images and k % 10 == 0:
                data = np.frombuffer(images[k // 10 % len(images)], np.uint8)
                msg = msg_class("sensor_msgs/msg/CompressedImage")(
                    header=header(t, "camera"), format="jpeg", data=data)
                log.write_ros("/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
                              msg, t)


def chunks(flips: int) -> str:
    """Per chunk size: file size, write and read time, and the IMU time one flipped byte of the
    data section loses (median and worst over ``flips`` seeded flips), for an IMU-only log and
    one with 720p JPEG frames at 20 Hz."""
    import warnings

    import cv2

    from data.mcap_reader import LogWarning
    from tools.sim.scenario import Scenario
    from tools.sim.simulator import simulate

    sim = simulate(Scenario().replace(approach={"duration_s": 20.0}), observe_frames=False)
    # every frame distinct, as in a real log (repeated frames would compress across a chunk)
    jpegs = [cv2.imencode(".jpg", sim.image(f), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
             for f in sim.frames[:400]]
    rows = ["| log | chunk size | file MB | write s | read s | IMU lost per flipped byte, median "
            "/ worst s |", "|---|---|---|---|---|---|"]
    rng = np.random.default_rng(0)
    for label, seconds, images in (("IMU only, 60 s", 60.0, []),
                                   ("IMU + 720p JPEG 20 Hz, 20 s", 20.0, jpegs)):
        for size in (4 << 20, 1 << 20, 256 << 10, 64 << 10):
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "log.mcap"
                t0 = time.perf_counter()
                _approach_log(path, seconds, size, images)
                write = time.perf_counter() - t0
                t0 = time.perf_counter()
                total = sum(1 for e in LogReader(path, required=()) if e.topic == "/imu")
                read = time.perf_counter() - t0
                data = path.read_bytes()
                data_end = len(data) // 2  # flips land in the first half: the data section
                lost = []
                for pos in rng.integers(8, data_end, flips):
                    bad = bytearray(data)
                    bad[pos] ^= 0x55
                    damaged = Path(tmp) / "bad.mcap"
                    damaged.write_bytes(bytes(bad))
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", LogWarning)
                        got = sum(1 for e in LogReader(damaged, required=()) if e.topic == "/imu")
                    lost.append((total - got) / 200.0)
            rows.append(f"| {label} | {size >> 10} KiB | {len(data) / 1e6:.2f} | {write:.2f} | "
                        f"{read:.2f} | {np.median(lost):.2f} / {max(lost):.2f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_io", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("imu").add_argument("--messages", type=int, default=200_000)
    sub.add_parser("jpeg").add_argument("--frames", type=int, default=400)
    sub.add_parser("memory").add_argument("--gigabytes", type=float, default=2.0)
    sub.add_parser("decoders").add_argument("--messages", type=int, default=100_000)
    sub.add_parser("chunks").add_argument("--flips", type=int, default=40)
    args = parser.parse_args(argv)
    if args.what == "imu":
        print(imu(args.messages))
    elif args.what == "jpeg":
        print(jpeg(args.frames))
    elif args.what == "decoders":
        print(decoders(args.messages))
    elif args.what == "chunks":
        print(chunks(args.flips))
    else:
        print(memory(args.gigabytes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
