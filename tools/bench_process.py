"""``runway-nav process`` end to end: speed and accuracy of variants, run alternately in one run.

    python -m tools.bench_process [--repeats 3] [--first-pass | --guided]
                                  [--log LOG.mcap --runway-length M --runway-width M]

Without ``--log`` the default approach (seed 0) is simulated with rendered JPEG images and no
lines, as ``runway-nav simulate --no-lines`` writes it. Each variant processes the same log
(:func:`tools.process.process_log`, then :func:`tools.process.write_outputs` into a temporary
folder), the variants taking turns ``--repeats`` times; the table gives each phase's fastest
time (s), the whole run's (``total``: the command's own ``timings_s.total_s``, what it prints;
``+ outputs``: with the outputs written), the log's duration over each, and the smoother's RMSE
over the last 30 s against the log's truth. "detection" is the first pass (two passes) or the
one pass (``single_pass``); "again from the smoother" the guided second pass, or the one pass's
frames acquired from images alone inside the smoother's span searched again (after a lost
runway; none on the default log). The machine is shared and noisy: compare
variants within a run.
``--first-pass`` times the first pass alone, its acquisitions run ahead in two workers or in
order (:func:`first_pass`); ``--guided`` the guided pass alone, in two workers or in one process
(:func:`guided_pass`).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from tools import process
from tools.logdata import load_log
from tools.process import ProcessConfig, RunwaySpec, process_log, write_outputs

PHASES = ("read_s", "workers_s", "detect_s", "detect_guided_s", "filter_s")


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    config: ProcessConfig
    jobs: int = 1
    decode_ahead: int = process.DECODE_AHEAD
    inherit_images: bool = process.INHERIT_IMAGES
    acquire_ahead: bool = process.ACQUIRE_AHEAD


def variants(base: ProcessConfig) -> list[Variant]:
    """The defaults in one and two processes; the other design of detection in one and two
    (``single_pass``: one pass guided by the running filter, or a first pass and a second
    guided by its smoother, ``tools.process.ProcessConfig``); with two and the two passes: the
    first pass's acquisitions in order in the main process (``tools.process.ACQUIRE_AHEAD``
    off, as before the twelfth session; the workers still forked warm before the first pass),
    no workers before the guided pass, which is sent the images pickled
    (``tools.process.INHERIT_IMAGES`` off: the tenth session's way), and the first pass
    tracking every fourth frame (``first_pass_track_every = 4``, not the default)."""
    other = dataclasses.replace(base, single_pass=not base.single_pass)
    two = other if base.single_pass else base
    sparse = dataclasses.replace(two, first_pass_track_every=4)
    name = "single_pass = true" if other.single_pass else "single_pass = false"
    return [
        Variant("the defaults, 1 process", base, 1),
        Variant("the defaults, --jobs 2", base, 2),
        Variant(f"{name}, 1 process", other, 1),
        Variant(f"{name}, --jobs 2", other, 2),
        Variant("two passes, acquisitions in order, --jobs 2", two, 2, acquire_ahead=False),
        Variant("two passes, no workers before the guided pass, images pickled, --jobs 2", two,
                2, inherit_images=False),
        Variant("two passes, first_pass_track_every = 4, --jobs 2", sparse, 2),
    ]


def _run(path: Path, variant: Variant, folder: Path) -> dict:
    depth, process.DECODE_AHEAD = process.DECODE_AHEAD, variant.decode_ahead
    inherit, process.INHERIT_IMAGES = process.INHERIT_IMAGES, variant.inherit_images
    ahead, process.ACQUIRE_AHEAD = process.ACQUIRE_AHEAD, variant.acquire_ahead
    try:
        summary = write_outputs(process_log(path, variant.config, variant.jobs), folder)
    finally:
        process.DECODE_AHEAD, process.INHERIT_IMAGES = depth, inherit
        process.ACQUIRE_AHEAD = ahead
    return summary


def bench(path: Path, config: ProcessConfig, repeats: int) -> str:
    runs: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for _ in range(repeats):
            for k, variant in enumerate(variants(config)):
                runs.setdefault(variant.name, []).append(
                    _run(path, variant, Path(scratch) / str(k)))
    rows = ["| variant | frames with lines | read | workers started | detection | again from the smoother "
            "| filters | total | + outputs | × real time (total / + outputs) "
            "| smoothed RMSE last 30 s (cross / along / height) m |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, summaries in runs.items():
        timings = [s["timings_s"] for s in summaries]
        best = {k: min(t.get(k, 0.0) for t in timings) for k in PHASES}
        total = min(t["total_s"] for t in timings)
        whole = min(t["total_s"] + t["outputs_s"] for t in timings)
        s = summaries[0]
        truth = s.get("truth", {}).get("smoother", {})
        rmse = truth.get("rmse_position_last_30s_m (cross, along, height)", [np.nan] * 3)
        rows.append(f"| {name} | {s['frames_with_lines']} | {best['read_s']:.2f} | "
                    f"{best['workers_s']:.2f} | {best['detect_s']:.2f} | {best['detect_guided_s']:.2f} | "
                    f"{best['filter_s']:.2f} | {total:.2f} | {whole:.2f} | "
                    f"{s['duration_s'] / total:.1f} / {s['duration_s'] / whole:.1f} | "
                    + " / ".join(f"{v:.2f}" for v in rmse) + " |")
    return "\n".join(rows)


def first_pass(path: Path, config: ProcessConfig, repeats: int) -> str:
    """The first pass alone (:func:`tools.process.frame_lines`) with two workers, its
    acquisitions run ahead in them or in order in this process, taking turns ``repeats``
    times; the workers forked once, warm (:func:`tools.process.worker_pool`)."""
    log = load_log(path, config.topics.as_request())
    runway = config.runway.build()
    mounting = process.camera_mounting(log, config)
    R_cb = None if mounting is None else mounting[0]
    seconds: dict[str, list[float]] = {"run ahead in the workers": [], "in order here": []}
    with process.worker_pool(log.images, 2, log.camera, runway, config.detector) as workers:
        for _ in range(repeats):
            for name, ahead in zip(seconds, (workers, None), strict=True):
                started = time.perf_counter()
                process.frame_lines(log, runway, config, R_cb=R_cb, workers=ahead)
                seconds[name].append(time.perf_counter() - started)
    rows = ["| the first pass's acquisitions | s, each run | fastest | median |", "|---|---|---|---|"]
    rows += [f"| {name} | {' '.join(f'{v:.2f}' for v in runs)} | {min(runs):.2f} | "
             f"{float(np.median(runs)):.2f} |" for name, runs in seconds.items()]
    return "\n".join(rows)


def guided_pass(path: Path, config: ProcessConfig, repeats: int) -> str:
    """The guided pass alone (:func:`tools.process.guided_lines`) from the first pass's smoother,
    in two forked workers and in one process (which decodes ahead on a thread), taking turns
    ``repeats`` times: how far two processes are from twice one's throughput."""
    from fusion.measurements import CameraRig
    from fusion.pipeline import run_filter

    log = load_log(path, config.topics.as_request())
    runway = config.runway.build()
    mounting = process.camera_mounting(log, config)
    rig = CameraRig(log.camera, *mounting)
    first = process.frame_lines(log, runway, config, R_cb=mounting[0])
    smoothed = run_filter(log.imu, log.frame_stamps, first.lines, rig, runway,
                          process.earth_model(config.earth),
                          process.filter_config(config.filter, first.source)).smoothed
    seconds: dict[str, list[float]] = {"two workers": [], "one process": []}
    with process.worker_pool(log.images, 2, log.camera, runway, config.detector) as workers:
        for _ in range(repeats):
            for name, jobs in zip(seconds, (2, 1), strict=True):
                started = time.perf_counter()
                process.guided_lines(log, runway, config.detector, rig, smoothed, first, jobs,
                                workers if jobs > 1 else None)
                seconds[name].append(time.perf_counter() - started)
    rows = ["| the guided pass | s, each run | fastest | median |", "|---|---|---|---|"]
    rows += [f"| {name} | {' '.join(f'{v:.2f}' for v in runs)} | {min(runs):.2f} | "
             f"{float(np.median(runs)):.2f} |" for name, runs in seconds.items()]
    return "\n".join(rows)


def _default_log(folder: Path) -> tuple[Path, RunwaySpec]:
    from tools.sim.log import write_simulation
    from tools.sim.scenario import Scenario
    from tools.sim.simulator import simulate

    sim = simulate(Scenario(seed=0))
    path = folder / "default.mcap"
    write_simulation(sim, path, simulated_lines=False)
    r = sim.runway
    return path, RunwaySpec(2 * r.half_length, 2 * r.half_width)


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_process", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--log", type=Path, default=None, help="a log instead of the default")
    parser.add_argument("--runway-length", type=float, default=3000.0, metavar="M")
    parser.add_argument("--runway-width", type=float, default=45.0, metavar="M")
    parser.add_argument("--first-pass", action="store_true",
                        help="time the first pass alone, its acquisitions run ahead or in order")
    parser.add_argument("--guided", action="store_true",
                        help="time the guided pass alone, in two workers and in one process")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        if args.log is None:
            path, runway = _default_log(Path(folder))
        else:
            path, runway = args.log, RunwaySpec(args.runway_length, args.runway_width)
        config = dataclasses.replace(ProcessConfig(), runway=runway)
        if args.first_pass:
            print(first_pass(path, config, args.repeats))
        elif args.guided:
            print(guided_pass(path, config, args.repeats))
        else:
            print(bench(path, config, args.repeats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
