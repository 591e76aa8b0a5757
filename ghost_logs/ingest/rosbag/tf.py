"""Transforms of ``/tf_static`` and ``/tf`` over time, for the rosbag importer."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np

from ghost_logs.ingest.rosbag.bag import stamp_ns, tf_matrix


class TfBuffer:
    """Transforms of ``/tf_static`` and ``/tf`` over time; lookups by nearest previous sample."""

    def __init__(self) -> None:
        self._parent: dict[str, str] = {}
        self._static: dict[str, np.ndarray] = {}
        self._dyn: dict[str, tuple[list[int], list[np.ndarray]]] = defaultdict(lambda: ([], []))
        self._sorted: dict[str, tuple[np.ndarray, list[np.ndarray]]] = {}

    def add(self, tf: Any, static: bool) -> None:
        parent, child = tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/")
        self._parent[child] = parent
        T = tf_matrix(tf.transform)
        if static:
            self._static[child] = T
        else:
            times, mats = self._dyn[child]
            times.append(stamp_ns(tf.header.stamp))
            mats.append(T)
            self._sorted.pop(child, None)

    def _edge(self, child: str, t_ns: int | None) -> np.ndarray | None:
        if child in self._static:
            return self._static[child]
        if child not in self._sorted:
            times, mats = self._dyn[child]
            order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
            self._sorted[child] = (np.asarray(times, dtype=np.int64)[order], [mats[i] for i in order])
        times, mats = self._sorted[child]
        if t_ns is None or not len(times):
            return None
        i = int(np.searchsorted(times, t_ns, side="right")) - 1
        return mats[i] if i >= 0 else None

    def _chain(self, frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in self._parent:
            p = self._parent[chain[-1]]
            if p in seen:
                break
            chain.append(p)
            seen.add(p)
        return chain

    def _common(self, target: str, source: str) -> tuple[list[str], list[str], str | None]:
        a, b = self._chain(target), self._chain(source)
        return a, b, next((f for f in b if f in a), None)

    def knows(self, frame: str) -> bool:
        return frame in self._parent or any(p == frame for p in self._parent.values())

    def dynamic_edges(self, target: str, source: str) -> list[str]:
        """Child frames of the non-static transforms between ``target`` and ``source``."""
        a, b, common = self._common(target, source)
        if common is None:
            return []
        path = a[: a.index(common)] + b[: b.index(common)]
        return [c for c in path if c not in self._static]

    def first_time(self, child: str) -> int:
        return int(min(self._dyn[child][0]))

    def last_time(self, child: str) -> int:
        return int(max(self._dyn[child][0]))

    def lookup(self, target: str, source: str, t_ns: int | None = None) -> np.ndarray | None:
        """``T_target_source`` (4, 4) at ``t_ns``, or ``None`` when the frames are not connected (yet)."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        a, b, common = self._common(target, source)
        if common is None:
            return None

        def to_common(chain: list[str]) -> np.ndarray | None:
            T = np.eye(4)
            for child in chain[: chain.index(common)]:
                E = self._edge(child, t_ns)
                if E is None:
                    return None
                T = E @ T
            return T

        T_c_t, T_c_s = to_common(a), to_common(b)
        if T_c_t is None or T_c_s is None:
            return None
        return np.linalg.inv(T_c_t) @ T_c_s
