"""The PNG plots of ``runway-nav process`` (matplotlib, Agg: no display needed).

* ``trajectory.png``: the path from above and from the side, filtered, smoothed and the truth;
* ``errors.png``: position errors (cross-track, along-track, height) against the truth with the
  filter's ±3σ, when the log has a truth, else the filter's 1σ;
* ``nis.png``: NIS per update over time against its 99 % χ² bound, gated updates marked;
* ``detections.png``: per frame, lines found or why not, and the detection quality.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2

if TYPE_CHECKING:
    from tools.process import ProcessResult


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


class BackgroundPlots:
    """:func:`write_plots` in a forked process while the caller writes the other outputs
    (the plots take two seconds of matplotlib, the MCAP another one and a half); in the caller
    where ``fork`` is not the platform's default way to start a process (macOS, Windows: a
    forked child of a process with system frameworks loaded may crash there) or the caller is
    a daemonic pool worker, which may not have children. :meth:`result` waits for the plots
    and raises what plotting raised."""

    def __init__(self, res: ProcessResult, out: Path) -> None:
        self._names: list[str] | None = None
        if (multiprocessing.current_process().daemon
                or multiprocessing.get_all_start_methods()[0] != "fork"):  # the default first
            self._names = write_plots(res, out)
            return
        context = multiprocessing.get_context("fork")
        self._receive, send = context.Pipe(duplex=False)
        self._child = context.Process(target=_plot_child, args=(res, out, send), daemon=True)
        self._child.start()
        send.close()

    def result(self) -> list[str]:
        if self._names is not None:
            return self._names
        try:
            names, error = self._receive.recv()
        except EOFError:
            names, error = None, None
        self._child.join()
        self._receive.close()
        if error is not None:
            raise error
        if names is None:
            raise OSError(f"the plotting process ended with exit code {self._child.exitcode} "
                          "before writing its plots")
        self._names = names
        return names

    def cancel(self) -> None:
        """Stop the plotting process (the caller's own outputs failed)."""
        if self._names is None:
            self._child.terminate()
            self._child.join()
            self._receive.close()


def _plot_child(res: ProcessResult, out: Path, send) -> None:
    try:
        send.send((write_plots(res, out), None))
    except Exception as exc:  # handed to the parent, which raises it
        send.send((None, exc))
    finally:
        send.close()


def write_plots(res: ProcessResult, out: Path) -> list[str]:
    """The plots into ``out``; times are seconds from the log's first IMU sample."""
    plt = _pyplot()
    written = []
    for name, fn in (("trajectory.png", _trajectory), ("errors.png", _errors),
                     ("nis.png", _nis), ("detections.png", _detections)):
        fig = fn(plt, res)
        if fig is None:
            continue
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)
    return written


def _t0(res) -> float:
    return float(res.log.imu.t[0]) if res.log.imu is not None and len(res.log.imu) else 0.0


def _trajectory(plt, res):
    fig, (top, side) = plt.subplots(2, 1, figsize=(10, 7))
    series = []
    if res.log.truth is not None:
        series.append(("truth", res.log.truth.t, res.log.truth.position_w, "k-"))
    fr = res.result
    if fr is not None:
        series.append(("filter", fr.epochs.t, fr.epochs.position_w, "C0."))
        if fr.smoothed is not None:
            series.append(("smoother", fr.smoothed.t, fr.smoothed.position_w, "C1-"))
    elif res.free_ins is not None:
        series.append(("free INS", res.free_ins.t, res.free_ins.position_w, "C3-"))
    if not series:
        plt.close(fig)
        return None
    for label, _, p, style in series:
        top.plot(p[:, 1], p[:, 0], style, ms=2, label=label)
        side.plot(p[:, 1], -p[:, 2], style, ms=2, label=label)
    top.set_ylabel("cross-track x (m)")
    side.set_ylabel("height -z (m)")
    side.set_xlabel("distance along the runway axis y (m, threshold at +L)")
    for ax in (top, side):
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    top.set_title(f"{res.log.path.name}: trajectory in the runway frame")
    fig.tight_layout()
    return fig


def _errors(plt, res):
    fr = res.result
    if fr is None:
        return None
    from fusion.metrics import truth_at

    h = fr.epochs
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    names = ("cross-track x", "along-track y", "height z")
    truth = res.log.truth
    if truth is not None:
        keep = (h.t >= truth.t[0]) & (h.t <= truth.t[-1])
        p_true, _, _ = truth_at(truth, h.t[keep])
        err = h.position_w[keep] - p_true
        t = h.t[keep] - _t0(res)
        sig = h.std[keep, 0:3]
        for i, ax in enumerate(axes):
            ax.plot(t, err[:, i], "C0.", ms=2, label="filter error")
            ax.fill_between(t, -3 * sig[:, i], 3 * sig[:, i], color="C0", alpha=0.15,
                            label="±3σ")
            if fr.smoothed is not None:
                ks = (fr.smoothed.t >= truth.t[0]) & (fr.smoothed.t <= truth.t[-1])
                ps, _, _ = truth_at(truth, fr.smoothed.t[ks])
                ax.plot(fr.smoothed.t[ks] - _t0(res), fr.smoothed.position_w[ks, i] - ps[:, i], "C1-",
                        lw=1, label="smoother error")
            ax.set_ylabel(f"{names[i]} (m)")
            ax.grid(alpha=0.3)
        axes[0].set_title("position error against the log's ground truth")
    else:
        for i, ax in enumerate(axes):
            ax.plot(h.t - _t0(res), h.std[:, i], "C0-", label="filter 1σ")
            ax.set_ylabel(f"{names[i]} σ (m)")
            ax.grid(alpha=0.3)
        axes[0].set_title("position uncertainty (the log has no ground truth)")
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("time from the log's start (s)")
    fig.tight_layout()
    return fig


def _nis(plt, res):
    fr = res.result
    if fr is None or len(fr.updates.time) == 0:
        return None
    u = fr.updates
    fig, ax = plt.subplots(figsize=(10, 4))
    status = np.array(u.status)
    nis = np.asarray(u.nis, float)
    for label, style in (("accepted", "C0."), ("gated", "C3x")):
        sel = (status == label) & np.isfinite(nis)
        ax.semilogy(u.time[sel] - _t0(res), nis[sel], style, ms=3, label=f"{label} ({sel.sum()})")
    dof = int(np.median(u.dof)) if len(u.dof) else 3
    ax.axhline(chi2.ppf(0.99, dof), color="k", lw=0.8, ls="--", label=f"99 % χ²({dof})")
    ax.axhline(dof, color="k", lw=0.8, label=f"expected {dof}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NIS")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("normalized innovation squared per update")
    fig.tight_layout()
    return fig


def _detections(plt, res):
    frames = res.frames
    if len(frames.reasons) == 0:
        return None
    t = res.log.frame_stamps - _t0(res)
    reasons = sorted(set(frames.reasons), key=lambda r: (r != "found", r))
    fig, (ax, q) = plt.subplots(2, 1, figsize=(10, 4.5), sharex=True,
                                gridspec_kw={"height_ratios": [2, 1]})
    for i, reason in enumerate(reasons):
        sel = np.array([r == reason for r in frames.reasons])
        ax.plot(t[sel], np.full(sel.sum(), i), "|", ms=12,
                color="C2" if reason == "found" else f"C{3 + i % 6}")
    ax.set_yticks(range(len(reasons)), [f"{r} ({frames.reasons.count(r)})" for r in reasons])
    ax.set_title(f"runway lines per frame ({frames.source})")
    q.plot(t, frames.quality, "C0.", ms=2)
    q.set_ylabel("quality")
    q.set_xlabel("time (s)")
    for a in (ax, q):
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig
