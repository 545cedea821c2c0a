"""A tree of tf2 transforms, to look up the camera–IMU extrinsics (or any other) from a log.

Transforms follow tf2: a transform (parent, child, t, q) maps child coordinates to parent,
``X_parent = R(q) X_child + t``. :meth:`TransformTree.lookup` composes the chain between any two
frames of the tree, inverting edges as needed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from data.errors import LogError
from data.events import TransformEvent


class TransformTree:
    """Static (or latest) transforms keyed by frame; later transforms of an edge replace it."""

    def __init__(self, events: Iterable[TransformEvent] = ()) -> None:
        self._edges: dict[str, dict[str, tuple[Rotation, NDArray[np.float64]]]] = {}
        for event in events:
            self.add(event)

    def add(self, event: TransformEvent) -> None:
        """Add (or replace) the edge ``parent <- child``; a transform that is not a rigid motion
        (zero or non-finite quaternion, non-finite translation), or one that closes a cycle (its
        frames already connected another way, so that a lookup would pick one path of two), is
        a :class:`LogError`."""
        q = np.asarray(event.rotation, float)
        t = np.asarray(event.translation, float)
        where = f"transform {event.parent!r} <- {event.child!r} on {event.topic}"
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-6:
            raise LogError(f"{where}: the rotation {q.tolist()} is not a unit quaternion")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise LogError(f"{where}: the translation {t.tolist()} is not finite")
        replaces = event.child in self._edges.get(event.parent, {})
        if not replaces and self._connected(event.parent, event.child):
            raise LogError(f"{where}: {event.parent!r} and {event.child!r} are already connected "
                           "through other transforms; a tf tree has one path between two frames")
        R = Rotation.from_quat(q)
        # parent <- child, and child <- parent
        self._edges.setdefault(event.parent, {})[event.child] = (R, t)
        self._edges.setdefault(event.child, {})[event.parent] = (R.inv(), -R.inv().apply(t))

    def _connected(self, a: str, b: str) -> bool:
        if a not in self._edges or b not in self._edges:
            return False
        seen, queue = {a}, deque([a])
        while queue:
            for other in self._edges[queue.popleft()]:
                if other == b:
                    return True
                if other not in seen:
                    seen.add(other)
                    queue.append(other)
        return False

    @property
    def frames(self) -> list[str]:
        return sorted(self._edges)

    def lookup(self, target: str, source: str) -> tuple[Rotation, NDArray[np.float64]]:
        """``(R, t)`` with ``X_target = R X_source + t``."""
        if target == source:
            return Rotation.identity(), np.zeros(3)
        for name in (target, source):
            if name not in self._edges:
                raise LogError(f"no transform mentions frame {name!r}; frames: "
                               f"{', '.join(self.frames) or '(none)'}")
        # breadth-first from the target; each edge maps its far frame into the near one
        best: dict[str, tuple[Rotation, NDArray]] = {target: (Rotation.identity(), np.zeros(3))}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            R_tf, t_tf = best[frame]  # X_target = R_tf X_frame + t_tf
            for other, (R, t) in self._edges[frame].items():
                if other in best:
                    continue
                best[other] = (R_tf * R, R_tf.apply(t) + t_tf)
                if other == source:
                    return best[other]
                queue.append(other)
        raise LogError(f"frames {target!r} and {source!r} are not connected by the transforms")
