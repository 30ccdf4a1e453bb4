"""The poses ``/slam/path`` shows: the newest ``max_length`` estimates, spaced apart.

Kept in numpy arrays with amortized O(1) appends, so the node encodes the path
(``agv_msgs_py.cdr.encode_path``) from two contiguous views without a per-pose object.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class PoseTrail:
    """A bounded trail of stamped planar poses (x [m], y [m], yaw [rad])."""

    def __init__(self, max_length: int) -> None:
        self._allocate(max_length)

    def _allocate(self, max_length: int) -> None:
        if max_length < 1:
            raise ValueError(f"max_length: must be >= 1, got {max_length}")
        self._max = int(max_length)
        self._stamps = np.zeros(2 * self._max, dtype=np.int64)
        self._poses = np.zeros((2 * self._max, 3))
        self._lo = self._hi = 0  # the trail is [lo, hi) of the buffers

    @property
    def max_length(self) -> int:
        return self._max

    def __len__(self) -> int:
        return self._hi - self._lo

    def add(self, stamp_ns: int, pose: npt.ArrayLike, min_spacing_m: float = 0.0) -> bool:
        """Append ``pose`` when it is at least ``min_spacing_m`` from the last one (or the
        trail is empty), dropping the oldest beyond ``max_length``; True when appended."""
        p = np.asarray(pose, dtype=float).reshape(3)
        if self._hi > self._lo:
            last = self._poses[self._hi - 1]
            if float(np.hypot(p[0] - last[0], p[1] - last[1])) < min_spacing_m:
                return False
        if self._hi == self._stamps.shape[0]:  # full buffer: move the newest to the front
            keep = self._max - 1
            self._stamps[:keep] = self._stamps[self._hi - keep:self._hi]
            self._poses[:keep] = self._poses[self._hi - keep:self._hi]
            self._lo, self._hi = 0, keep
        self._stamps[self._hi] = int(stamp_ns)
        self._poses[self._hi] = p
        self._hi += 1
        self._lo = max(self._lo, self._hi - self._max)
        return True

    def clear(self) -> None:
        self._lo = self._hi = 0

    def resize(self, max_length: int) -> None:
        """A new bound, keeping the newest poses that fit."""
        stamps, poses = self.stamps_ns[-max_length:].copy(), self.poses[-max_length:].copy()
        self._allocate(max_length)
        n = stamps.shape[0]
        self._stamps[:n], self._poses[:n], self._hi = stamps, poses, n

    @property
    def stamps_ns(self) -> IntArray:
        """(n,) stamps, oldest first (a view: copy it to keep it)."""
        return self._stamps[self._lo:self._hi]

    @property
    def poses(self) -> FloatArray:
        """(n, 3) poses, oldest first (a view: copy it to keep it)."""
        return self._poses[self._lo:self._hi]
