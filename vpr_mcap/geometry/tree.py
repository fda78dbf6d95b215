"""The transform tree of a log, as ROS tf2 holds it: each frame has one parent, by a static or a moving edge.

Static edges (``/tf_static``) hold one transform; moving edges (``/tf``) hold samples in time, interpolated
between neighbours (linear position, slerp rotation: :func:`~vpr_mcap.geometry.interpolate.interpolate_poses`)
and never extrapolated. A transform between two frames goes up from each to their common ancestor. A moving
edge keeps only the samples a later query can still need (:meth:`TransformTree.forget_before`), so a tree fed a
whole drive holds a window, not the drive. Pure numpy.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from vpr_mcap.geometry.interpolate import interpolate_poses
from vpr_mcap.geometry.se3 import invert

MAX_DEPTH = 64  # a chain longer than this is a loop in the tree (a frame its own ancestor)


@dataclass
class MovingEdge:
    """Samples of one moving edge: strictly increasing times (ns) and the ``T_parent_child`` at each."""

    parent: str
    times: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)

    def add(self, t_ns: int, T: np.ndarray) -> bool:
        """Append a sample; False (not kept) for one not later than the last."""
        if self.times and t_ns <= self.times[-1]:
            return False
        self.times.append(int(t_ns))
        self.poses.append(np.asarray(T, dtype=float))
        return True

    def at(self, t_ns: int) -> np.ndarray | None:
        """``T_parent_child`` at ``t_ns``; None outside the samples' span."""
        if not self.times or t_ns < self.times[0] or t_ns > self.times[-1]:
            return None
        i = bisect.bisect_left(self.times, t_ns)
        if self.times[i] == t_ns:
            return self.poses[i]
        lo = i - 1
        return interpolate_poses(np.array(self.times[lo:i + 1]), np.array(self.poses[lo:i + 1]), t_ns)[0]

    def forget_before(self, t_ns: int) -> None:
        """Drop the samples before the last one at or before ``t_ns`` (what interpolation at ``t_ns`` or later
        can never use)."""
        i = bisect.bisect_right(self.times, t_ns) - 1
        if i > 0:
            del self.times[:i], self.poses[:i]


class TransformTree:
    """Frames by child: a static edge ``(parent, T_parent_child)`` or a :class:`MovingEdge`; the last definition
    of a child wins (a frame has one parent, as in tf2)."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.moving: dict[str, MovingEdge] = {}

    # ------------------------------------------------------------------ input

    def add_static(self, parent: str, child: str, T: np.ndarray) -> None:
        self.moving.pop(child, None)
        self.static[child] = (parent, np.asarray(T, dtype=float))

    def add_moving(self, parent: str, child: str, t_ns: int, T: np.ndarray) -> bool:
        """A sample of a moving edge; False when it is not later than the edge's last (not kept)."""
        self.static.pop(child, None)
        edge = self.moving.get(child)
        if edge is None or edge.parent != parent:
            edge = self.moving[child] = MovingEdge(parent)
        return edge.add(t_ns, T)

    def forget_before(self, t_ns: int) -> None:
        """Keep on every moving edge only what a query at ``t_ns`` or later can use."""
        for edge in self.moving.values():
            edge.forget_before(t_ns)

    # ------------------------------------------------------------------ structure

    def parent_of(self, frame: str) -> str | None:
        if frame in self.static:
            return self.static[frame][0]
        if frame in self.moving:
            return self.moving[frame].parent
        return None

    def ancestors(self, frame: str) -> list[str]:
        """``frame`` and each frame above it, up to its root (a loop is a ``ValueError``)."""
        out = [frame]
        while (parent := self.parent_of(out[-1])) is not None:
            if parent in out or len(out) > MAX_DEPTH:
                raise ValueError(f"the transforms above frame {frame!r} form a loop ({' -> '.join([*out, parent])})")
            out.append(parent)
        return out

    def is_moving(self, frame: str) -> bool:
        return frame in self.moving

    @property
    def frames(self) -> set[str]:
        children = set(self.static) | set(self.moving)
        return children | {self.parent_of(c) or c for c in children}

    # ------------------------------------------------------------------ transforms

    def _up(self, frame: str, ancestor: str, t_ns: int | None) -> np.ndarray | None:
        """``T_ancestor_frame`` up the tree (moving edges at ``t_ns``); None where a moving edge cannot say."""
        T = np.eye(4)
        while frame != ancestor:
            if frame in self.static:
                parent, edge = self.static[frame]
            else:
                moving = self.moving[frame]
                parent = moving.parent
                found = moving.at(t_ns) if t_ns is not None else None
                if found is None:
                    return None
                edge = found
            T = edge @ T
            frame = parent
        return T

    def lookup(self, target: str, source: str, t_ns: int | None = None) -> np.ndarray | None:
        """``T_target_source`` (maps ``source`` points into ``target``) at ``t_ns`` through the frames' common
        ancestor; None when they share none or a moving edge on the way has no sample around ``t_ns`` (or no
        time was given: static edges only)."""
        up_source, up_target = self.ancestors(source), self.ancestors(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            return None
        T_common_source = self._up(source, common, t_ns)
        T_common_target = self._up(target, common, t_ns)
        if T_common_source is None or T_common_target is None:
            return None
        if target == common:
            return T_common_source
        return invert(T_common_target) @ T_common_source

    def static_between(self, target: str, source: str) -> bool:
        """Whether every edge between the two frames is static (their transform never changes)."""
        up_source, up_target = self.ancestors(source), self.ancestors(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            return False
        path = up_source[:up_source.index(common)] + up_target[:up_target.index(common)]
        return not any(f in self.moving for f in path)
