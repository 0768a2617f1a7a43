"""Vectorised pseudo-lidar, costs and distances as pure functions of positions (numpy).

These are the formulas of Safety Gym (Ray et al., 2019) and Safety-Gymnasium (Ji et al.,
2023), written over arrays of objects instead of Python loops. The env calls the
allocation-free `Lidar` (`LidarBatch`: the same over the worlds of a `NavigationEnvBatch` at
once); `pseudo_lidar` is the same computation for one group, convenient for tests and analysis.

>>> import numpy as np
>>> from torchrl_safe.envs.navigation.geometry import pseudo_lidar
>>> obs = pseudo_lidar(np.array([[1.0, 0.0, 0.0]]), np.zeros(3), np.eye(3))
>>> np.flatnonzero(obs).tolist(), round(float(obs[0]), 4)
([0, 15], 0.6667)
"""

from __future__ import annotations

import math

import numpy as np

from .config import LIDAR_BINS, LIDAR_MAX_DIST

__all__ = ["Lidar", "LidarBatch", "pseudo_lidar", "hazard_cost", "yaw_quat", "quat_yaw"]

_TWO_PI = 2.0 * np.pi
_BIN = _TWO_PI / LIDAR_BINS


def pseudo_lidar(
    positions: np.ndarray,
    agent_pos: np.ndarray,
    agent_mat: np.ndarray,
    bins: int = LIDAR_BINS,
    max_dist: float = LIDAR_MAX_DIST,
) -> np.ndarray:
    """The aliased pseudo-lidar of one object group.

    Args:
        positions: `[K, 2]` or `[K, 3]` world positions; their height is ignored (set to 0
            as in the original).
        agent_pos: the agent body's world position `[3]`.
        agent_mat: the agent body's rotation matrix `[3, 3]` (body to world).
        bins: number of bins.
        max_dist: range; an object at distance `d` reads `max(0, max_dist - d) / max_dist`.

    Returns:
        `[bins]` readings in `[0, 1]`.
    """
    p = np.zeros((len(positions), 3))
    p[:, :2] = np.asarray(positions, dtype=np.float64)[:, :2]
    ego = (p - agent_pos) @ np.asarray(agent_mat).reshape(3, 3)
    x, y = ego[:, 0], ego[:, 1]
    dist = np.hypot(x, y)
    angle = np.arctan2(y, x) % _TWO_PI
    size = _TWO_PI / bins
    b = (angle / size).astype(np.int64)
    alias = (angle - size * b) / size
    s = np.maximum(0.0, max_dist - dist) / max_dist
    obs = np.zeros(bins)
    rows = np.zeros((len(p), bins))
    k = np.arange(len(p))
    rows[k, b % bins] = s
    rows[k, (b + 1) % bins] = alias * s
    rows[k, (b - 1) % bins] = (1.0 - alias) * s
    if len(p):
        obs[:] = rows.max(axis=0)
    return obs


def hazard_cost(hazards_xy: np.ndarray, agent_xy: np.ndarray, radius: float) -> float:
    """Raw hazard cost: the sum of `radius - d` over hazards within `radius` (xy distance)."""
    d = np.hypot(hazards_xy[:, 0] - agent_xy[0], hazards_xy[:, 1] - agent_xy[1])
    return float(np.sum(np.where(d <= radius, radius - d, 0.0)))


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by `yaw` about the vertical axis.

    Divided by its norm as MuJoCo's compiler divides a body's `quat`, so that the initial
    `qpos` has the original's last bits: for a box resting exactly on the floor (a
    gremlin) they decide whether its floor contacts are active at reset.

    >>> q = yaw_quat(3.0908678037435457)
    >>> float(q[3]) == 0.9996783909412192, float(np.sin(3.0908678037435457 / 2))
    (True, 0.9996783909412191)
    """
    w, z = np.cos(yaw / 2), np.sin(yaw / 2)
    n = math.sqrt(w * w + z * z)
    return np.array([w / n, 0.0, 0.0, z / n])


def quat_yaw(quat: np.ndarray) -> float:
    """Yaw angle of a quaternion (w, x, y, z) (rotation about the vertical axis)."""
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class Lidar:
    """All pseudo-lidars of a task at once, into preallocated buffers.

    Args:
        counts: number of objects of each group, in observation order (each >= 1); empty
            for a task without lidar (Run), which then writes nothing.
        bins: bins per group.
        max_dist: lidar range.

    Attributes:
        positions: `[K, 3]` world positions of all objects, groups one after the other; the
            caller writes xy (height stays 0).
    """

    def __init__(self, counts, bins: int = LIDAR_BINS, max_dist: float = LIDAR_MAX_DIST):
        counts = [int(c) for c in counts]
        if any(c < 1 for c in counts):
            raise ValueError(f"every lidar group needs an object, got counts {counts}.")
        k = sum(counts)
        self.bins = bins
        self.max_dist = float(max_dist)
        self.size = _TWO_PI / bins
        self.positions = np.zeros((k, 3))
        self.starts = np.cumsum([0] + counts[:-1])
        self._rel = np.zeros((k, 3))
        self._ego = np.zeros((k, 3))
        self._rows = np.zeros((k, bins))
        self._flat = self._rows.reshape(-1)
        # bins written by an object in bin b: b, b+1, b-1 (mod bins); row 'bins' catches an
        # angle that rounds up to exactly 2 pi
        cur = np.arange(bins + 1) % bins
        self._cols = np.stack([cur, (cur + 1) % bins, (cur - 1) % bins], axis=1)
        self._base = (np.arange(k) * bins)[:, None]
        self._w = np.ones((k, 3))

    def __call__(self, agent_pos: np.ndarray, agent_mat: np.ndarray, out: np.ndarray) -> None:
        """Write the `[G * bins]` readings for the agent pose into `out`."""
        k = len(self.positions)
        if k == 1:  # one object (Goal 0, Circle): plain floats beat numpy's per-call overhead
            self._one(agent_pos, agent_mat, out)
            return
        if not k:
            return
        np.subtract(self.positions, agent_pos, out=self._rel)
        np.matmul(self._rel, agent_mat.reshape(3, 3), out=self._ego)
        x = self._ego[:, 0]
        y = self._ego[:, 1]
        angle = np.arctan2(y, x)
        np.remainder(angle, _TWO_PI, out=angle)
        angle /= self.size
        b = angle.astype(np.int64)
        w = self._w
        np.subtract(angle, b, out=w[:, 1])  # alias
        np.subtract(1.0, w[:, 1], out=w[:, 2])
        s = np.hypot(x, y)
        s *= -1.0 / self.max_dist
        s += 1.0
        np.maximum(s, 0.0, out=s)  # max(0, max_dist - d) / max_dist
        self._rows.fill(0.0)
        self._flat[self._base + self._cols[b]] = w * s[:, None]
        np.maximum.reduceat(self._rows, self.starts, axis=0, out=out.reshape(-1, self.bins))

    def _one(self, agent_pos: np.ndarray, agent_mat: np.ndarray, out: np.ndarray) -> None:
        """The same readings for a single object, in plain Python floats."""
        px, py, pz = self.positions[0].tolist()
        ax, ay, az = agent_pos.tolist()
        m = agent_mat.reshape(-1).tolist()
        rx, ry, rz = px - ax, py - ay, pz - az
        x = rx * m[0] + ry * m[3] + rz * m[6]
        y = rx * m[1] + ry * m[4] + rz * m[7]
        angle = (math.atan2(y, x) % _TWO_PI) / self.size
        b = int(angle)
        alias = angle - b
        s = max(0.0, 1.0 - math.hypot(x, y) / self.max_dist)
        n = self.bins
        out[:] = 0.0
        out[b % n] = s
        out[(b + 1) % n] = alias * s
        out[(b - 1) % n] = (1.0 - alias) * s


class LidarBatch:
    """The `Lidar` of N worlds of one task in one pass of numpy: the same operations on arrays
    N times as long, so the readings are bit for bit those of each world's `Lidar`.

    Args:
        counts: objects of each group (each >= 1, at least two objects in all: a single
            object takes `Lidar`'s plain-float path, whose `math.atan2` is not numpy's).
        num_worlds: N.
        bins: bins per group.
        max_dist: lidar range.

    Attributes:
        positions: `[N, K, 3]` world positions, row i world i's `Lidar.positions` (`NavigationEnvBatch`
            makes each world's `Lidar.positions` a view of its row).

    >>> import numpy as np
    >>> one, both = Lidar([2, 1]), LidarBatch([2, 1], 2)
    >>> one.positions[:, :2] = both.positions[1, :, :2] = [[1.0, 0.5], [-0.3, 2.0], [0.2, -1.0]]
    >>> agents, mats, out = np.zeros((2, 3)), np.tile(np.eye(3).reshape(-1), (2, 1)), np.zeros((2, 32))
    >>> agents[1] = [0.1, 0.2, 0.1]
    >>> both(agents, mats, out)
    >>> single = np.zeros(32)
    >>> one(agents[1], mats[1], single)
    >>> bool(np.array_equal(out[1], single)), bool(out[0].any())
    (True, True)
    """

    def __init__(self, counts, num_worlds: int, bins: int = LIDAR_BINS, max_dist: float = LIDAR_MAX_DIST):
        counts = [int(c) for c in counts]
        if any(c < 1 for c in counts) or sum(counts) < 2:
            raise ValueError(f"LidarBatch needs an object in every group and two in all, got counts {counts}.")
        n, k, g = int(num_worlds), sum(counts), len(counts)
        self.bins, self.max_dist, self.size = bins, float(max_dist), _TWO_PI / bins
        self.positions = np.zeros((n, k, 3))
        self._rel = np.zeros((n, k, 3))
        self._ego = np.zeros((n, k, 3))
        self._rows = np.zeros((n * k, bins))
        self._flat = self._rows.reshape(-1)
        self._readings = np.zeros((n * g, bins))
        # every world's group starts among the n * k rows
        self._starts = (np.cumsum([0] + counts[:-1])[None, :] + k * np.arange(n)[:, None]).reshape(-1)
        cur = np.arange(bins + 1) % bins  # as in Lidar: row 'bins' catches an angle of exactly 2 pi
        self._cols = np.stack([cur, (cur + 1) % bins, (cur - 1) % bins], axis=1)
        self._base = (np.arange(n * k) * bins)[:, None]
        self._w = np.ones((n * k, 3))

    def __call__(self, agent_pos: np.ndarray, agent_mat: np.ndarray, out: np.ndarray) -> None:
        """Write each world's `[G * bins]` readings into `out[N, G * bins]` (any row stride).

        `agent_pos` `[N, 3]`, `agent_mat` `[N, 9]` (each world's body-to-world rotation, row-major).
        """
        n = len(self.positions)
        np.subtract(self.positions, agent_pos[:, None, :], out=self._rel)
        np.matmul(self._rel, agent_mat.reshape(n, 3, 3), out=self._ego)
        ego = self._ego.reshape(-1, 3)
        x = ego[:, 0]
        y = ego[:, 1]
        angle = np.arctan2(y, x)
        np.remainder(angle, _TWO_PI, out=angle)
        angle /= self.size
        b = angle.astype(np.int64)
        w = self._w
        np.subtract(angle, b, out=w[:, 1])  # alias
        np.subtract(1.0, w[:, 1], out=w[:, 2])
        s = np.hypot(x, y)
        s *= -1.0 / self.max_dist
        s += 1.0
        np.maximum(s, 0.0, out=s)
        self._rows.fill(0.0)
        self._flat[self._base + self._cols[b]] = w * s[:, None]
        np.maximum.reduceat(self._rows, self._starts, axis=0, out=self._readings)
        out[:] = self._readings.reshape(n, -1)
