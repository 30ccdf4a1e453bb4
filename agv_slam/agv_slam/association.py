"""Data association for EKF-SLAM: Mahalanobis nearest neighbour and the tentative list.

Pure numpy, no rclpy. Rules, per set of detections taken at one instant:

* ``d²_ij = ν_ijᵀ S_j⁻¹ ν_ij`` between detection i and landmark j (bearing wrapped).
* A detection whose nearest landmark lies inside the χ² (2 dof) gate is matched to it —
  unless a second landmark is inside the gate too (ambiguous, discarded).
* A detection farther than ``new_threshold`` from every landmark is a new-landmark
  candidate; between the gate and that threshold it is ambiguous and discarded, so a
  poorly predicted rod never spawns a duplicate of itself.
* One landmark takes at most one detection per scan (the closest; others discarded).
* New candidates feed :class:`TentativeLandmarks`; a tentative becomes a landmark after
  ``min_sightings`` sightings (so a one-off spurious detection never enters the state).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angles

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Association:
    """Outcome of :func:`associate_nearest_neighbour` (indices into the detections)."""

    matches: tuple[tuple[int, int], ...]  # (detection, landmark), sorted by detection
    new: tuple[int, ...]
    ambiguous: tuple[int, ...]


def mahalanobis_table(z: FloatArray, zhat: FloatArray, S: FloatArray) -> FloatArray:
    """(m, n) squared Mahalanobis distances of m observations to n predictions.

    ``z`` (m, 2) and ``zhat`` (n, 2) are (range, bearing); ``S`` (n, 2, 2) the innovation
    covariances. The 2×2 inverses are closed-form.
    """
    nu = z[:, None, :] - zhat[None, :, :]
    nu[..., 1] = wrap_angles(nu[..., 1])
    a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
    det = a * d - b * c
    n0, n1 = nu[..., 0], nu[..., 1]
    return (d * n0 * n0 - (b + c) * n0 * n1 + a * n1 * n1) / det


def associate_nearest_neighbour(d2: FloatArray, gate: float, new_threshold: float
                                ) -> Association:
    """Apply the module's rules to an (m, n) table of squared Mahalanobis distances."""
    m, n = d2.shape
    if n == 0:
        return Association((), tuple(range(m)), ())
    order = np.argsort(d2, axis=1, kind="stable")
    rows = np.arange(m)
    best = order[:, 0]
    d_best = d2[rows, best]
    d_second = d2[rows, order[:, 1]] if n > 1 else np.full(m, np.inf)
    new = [i for i in range(m) if d_best[i] > new_threshold]
    ambiguous = [i for i in range(m)
                 if gate <= d_best[i] <= new_threshold or (d_best[i] < gate and d_second[i] < gate)]
    claims: dict[int, int] = {}
    for i in range(m):
        if d_best[i] < gate and d_second[i] >= gate:
            j = int(best[i])
            other = claims.get(j)
            if other is None or d_best[i] < d_best[other]:
                if other is not None:
                    ambiguous.append(other)
                claims[j] = i
            else:
                ambiguous.append(i)
    matches = tuple(sorted((i, j) for j, i in claims.items()))
    return Association(matches, tuple(new), tuple(sorted(ambiguous)))


@dataclass
class TentativeLandmarks:
    """Candidate landmarks (map points) waiting for enough sightings to enter the state."""

    radius_m: float
    points: list[FloatArray] = field(default_factory=list)
    counts: list[int] = field(default_factory=list)
    last_seen_s: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.points)

    def clear(self) -> None:
        self.points.clear()
        self.counts.clear()
        self.last_seen_s.clear()

    def sight(self, point: FloatArray, stamp_s: float, exclude: set[int] | None = None
              ) -> tuple[int, int]:
        """Record a sighting at map ``point``; returns (tentative index, its sighting count).

        The nearest tentative within ``radius_m`` (not in ``exclude``, e.g. already sighted
        in this scan) absorbs it (running mean); otherwise a new tentative starts.
        """
        best, best_d = -1, self.radius_m
        for k, p in enumerate(self.points):
            if exclude and k in exclude:
                continue
            dist = float(np.hypot(*(p - point)))
            if dist <= best_d:
                best, best_d = k, dist
        if best < 0:
            self.points.append(np.asarray(point, dtype=float).copy())
            self.counts.append(1)
            self.last_seen_s.append(stamp_s)
            return len(self.points) - 1, 1
        n = self.counts[best] + 1
        self.points[best] = self.points[best] + (point - self.points[best]) / n
        self.counts[best] = n
        self.last_seen_s[best] = stamp_s
        return best, n

    def remove(self, index: int) -> None:
        del self.points[index], self.counts[index], self.last_seen_s[index]

    def expire(self, stamp_s: float, timeout_s: float) -> int:
        """Drop tentatives not seen for more than ``timeout_s``; returns how many."""
        keep = [k for k, t in enumerate(self.last_seen_s) if stamp_s - t <= timeout_s]
        dropped = len(self.points) - len(keep)
        if dropped:
            self.points = [self.points[k] for k in keep]
            self.counts = [self.counts[k] for k in keep]
            self.last_seen_s = [self.last_seen_s[k] for k in keep]
        return dropped
