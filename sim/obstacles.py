"""Static obstacles: circles and polygons, with vectorised line-of-sight and ray casting.

Used by the UWB model (a range whose line of sight crosses an obstacle is NLOS) and by the
lidar (§4: the leader sees obstacles). Every obstacle has a bounding circle, kept in a
KD-tree, so that the exact tests run only on the few (segment, obstacle) candidates a
broad phase leaves: the cost follows the number of segments near obstacles, not
segments x obstacles.

Pure: arrays in, arrays out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from protocol.scenario import ObstacleSpec

__all__ = ["Obstacles", "expand"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def expand(counts: IntArray) -> tuple[IntArray, IntArray]:
    """Flatten a ragged "item k has counts[k] children" layout.

    Returns
    -------
    owner : (sum(counts),) int
        The item each child belongs to.
    rank : (sum(counts),) int
        0, 1, … within each item.
    """
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    owner = np.repeat(np.arange(counts.shape[0], dtype=np.int64), counts)
    starts = np.cumsum(counts) - counts
    rank = np.arange(total, dtype=np.int64) - np.repeat(starts, counts)
    return owner, rank


def _cross(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray) -> FloatArray:
    return np.asarray(ax * by - ay * bx, dtype=np.float64)


class Obstacles:
    """The scenario's obstacles, prepared for batch geometry.

    Parameters
    ----------
    specs : sequence of ObstacleSpec
        Circles (``center``, ``radius``) and polygons (``points``).

    Attributes
    ----------
    center : (O,) x 2 [m, world]
        Bounding-circle centres (a circle's own centre; a polygon's vertex mean).
    radius : (O,) [m]
        Bounding-circle radii (a circle's own radius).
    is_circle : (O,) bool
    edge_a, edge_b : (E, 2) [m, world]
        Polygon edges; obstacle o's are ``edge_off[o]:edge_off[o+1]`` (none for circles).
    """

    def __init__(self, specs: Sequence[ObstacleSpec]) -> None:
        centers, radii, is_circle, ea, eb, counts = [], [], [], [], [], []
        for spec in specs:
            if spec.kind == "circle":
                centers.append(spec.center)
                radii.append(spec.radius)
                is_circle.append(True)
                counts.append(0)
            else:
                pts = np.asarray(spec.points, dtype=np.float64)
                c = pts.mean(axis=0)
                centers.append((float(c[0]), float(c[1])))
                radii.append(float(np.max(np.linalg.norm(pts - c, axis=1))))
                is_circle.append(False)
                ea.append(pts)
                eb.append(np.roll(pts, -1, axis=0))
                counts.append(len(pts))
        self.center: FloatArray = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        self.radius: FloatArray = np.asarray(radii, dtype=np.float64)
        self.is_circle: BoolArray = np.asarray(is_circle, dtype=bool)
        self.edge_a: FloatArray = np.vstack(ea) if ea else np.zeros((0, 2))
        self.edge_b: FloatArray = np.vstack(eb) if eb else np.zeros((0, 2))
        self.edge_count: IntArray = np.asarray(counts, dtype=np.int64)
        self.edge_off: IntArray = np.concatenate([[0], np.cumsum(self.edge_count)]).astype(np.int64)
        self.max_radius = float(self.radius.max()) if len(self.radius) else 0.0
        self._tree = cKDTree(self.center) if len(self.radius) else None

    def __len__(self) -> int:
        return int(self.radius.shape[0])

    def near(
        self, points: FloatArray, reach: float, tree: cKDTree | None = None
    ) -> tuple[IntArray, IntArray]:
        """Every (point, obstacle) with the obstacle's boundary within ``reach`` of the point.

        Parameters
        ----------
        points : (K, 2) [m, world]
        reach : float [m]
        tree : cKDTree, optional
            A KD-tree of ``points`` already built.

        Returns
        -------
        point, obstacle : (Q,) int
            Sorted by point.
        """
        if self._tree is None or len(points) == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        if tree is None:
            tree = cKDTree(points)
        pairs = tree.sparse_distance_matrix(
            self._tree, reach + self.max_radius, output_type="ndarray"
        )
        pi = pairs["i"].astype(np.int64)
        oi = pairs["j"].astype(np.int64)
        keep = pairs["v"] <= reach + self.radius[oi]
        pi, oi = pi[keep], oi[keep]
        order = np.argsort(pi, kind="stable")
        return pi[order], oi[order]

    def blocked(self, a: FloatArray, b: FloatArray, seg: IntArray, obs: IntArray) -> BoolArray:
        """Which segments a→b cross an obstacle, testing only the given candidates.

        Parameters
        ----------
        a, b : (S, 2) [m, world]
            Segment end points.
        seg, obs : (K,) int
            Candidate (segment, obstacle) pairs, e.g. from a broad phase.

        Returns
        -------
        (S,) bool
            True where the segment passes through a circle (closer to its centre than
            the radius) or properly crosses a polygon edge.
        """
        out = np.zeros(a.shape[0], dtype=bool)
        if seg.shape[0] == 0:
            return out
        circ = self.is_circle[obs]
        cs, co = seg[circ], obs[circ]
        if cs.shape[0]:
            ax, ay = a[cs, 0], a[cs, 1]
            dx, dy = b[cs, 0] - ax, b[cs, 1] - ay
            fx, fy = ax - self.center[co, 0], ay - self.center[co, 1]
            dd = np.maximum(dx * dx + dy * dy, 1e-24)
            t = np.clip(-(fx * dx + fy * dy) / dd, 0.0, 1.0)
            qx, qy = fx + t * dx, fy + t * dy
            hit = qx * qx + qy * qy < self.radius[co] ** 2
            out[cs[hit]] = True
        ps, po = seg[~circ], obs[~circ]
        if ps.shape[0]:
            owner, rank = expand(self.edge_count[po])
            s = ps[owner]
            e = self.edge_off[po][owner] + rank
            ax, ay, bx, by = a[s, 0], a[s, 1], b[s, 0], b[s, 1]
            qax, qay = self.edge_a[e, 0], self.edge_a[e, 1]
            qbx, qby = self.edge_b[e, 0], self.edge_b[e, 1]
            dx, dy = bx - ax, by - ay
            ex, ey = qbx - qax, qby - qay
            o1 = _cross(dx, dy, qax - ax, qay - ay)
            o2 = _cross(dx, dy, qbx - ax, qby - ay)
            o3 = _cross(ex, ey, ax - qax, ay - qay)
            o4 = _cross(ex, ey, bx - qax, by - qay)
            hit = (o1 * o2 < 0.0) & (o3 * o4 < 0.0)
            out[s[hit]] = True
        return out

    def raycast(
        self,
        origin: FloatArray,
        heading: FloatArray,
        angle_min: float,
        angle_step: float,
        rays: int,
        max_range: float,
    ) -> FloatArray:
        """Distance along each ray of each sensor to the first obstacle, or ``max_range``.

        Parameters
        ----------
        origin : (K, 2) [m, world]
            Sensor positions.
        heading : (K,) [rad, world]
            Sensor headings; ray k of sensor s points at
            ``heading[s] + angle_min + k * angle_step``.
        angle_min, angle_step : float [rad, body]
        rays : int
        max_range : float [m]

        Returns
        -------
        (K, rays) [m]
            Exact distances to circles and polygon edges; a sensor inside a circle reads 0.

        Notes
        -----
        Broad phase: obstacles within ``max_range`` of the sensor (KD-tree), and of those
        only the rays inside the angle the bounding circle subtends (asin(ρ/d) either side
        of its bearing). The exact ray-circle and ray-edge tests run on those alone, so the
        cost follows the rays that can hit something, not rays x obstacles.
        """
        k = origin.shape[0]
        out = np.full(k * rays, float(max_range))
        if len(self) == 0 or k == 0:
            return out.reshape(k, rays)
        c_org, c_obs = self.near(origin, max_range)
        if c_org.shape[0] == 0:
            return out.reshape(k, rays)
        full = angle_step * rays >= 2.0 * np.pi - 1e-9
        vx = self.center[c_obs, 0] - origin[c_org, 0]
        vy = self.center[c_obs, 1] - origin[c_org, 1]
        d = np.sqrt(vx * vx + vy * vy)
        rho = self.radius[c_obs]
        inside = d <= rho
        half = np.arcsin(np.minimum(1.0, rho / np.maximum(d, 1e-12))) + 1e-9
        rel = np.arctan2(vy, vx) - heading[c_org] - angle_min
        if full:
            rel = np.mod(rel, 2.0 * np.pi)
        else:
            rel = np.mod(rel + angle_min + np.pi, 2.0 * np.pi) - np.pi - angle_min
        if angle_step > 0.0:
            k_lo = np.ceil((rel - half) / angle_step).astype(np.int64)
            k_hi = np.floor((rel + half) / angle_step).astype(np.int64)
        else:
            k_lo = np.zeros(c_org.shape[0], dtype=np.int64)
            k_hi = np.where(np.abs(rel) <= half, 0, -1).astype(np.int64)
        if not full:
            k_lo, k_hi = np.maximum(k_lo, 0), np.minimum(k_hi, rays - 1)
        k_lo = np.where(inside, 0, k_lo)
        count = np.clip(np.where(inside, rays, k_hi - k_lo + 1), 0, rays)
        q, rank = expand(count)
        ray = k_lo[q] + rank
        if full:
            ray = np.mod(ray, rays)
        org, obs = c_org[q], c_obs[q]
        theta = heading[org] + angle_min + angle_step * ray
        dx, dy = np.cos(theta), np.sin(theta)
        ox, oy = origin[org, 0], origin[org, 1]
        flat = org * rays + ray
        circ = self.is_circle[obs]
        if circ.any():
            ci = np.flatnonzero(circ)
            o = obs[ci]
            fx, fy = ox[ci] - self.center[o, 0], oy[ci] - self.center[o, 1]
            b = fx * dx[ci] + fy * dy[ci]
            cc = fx * fx + fy * fy - self.radius[o] ** 2
            disc = b * b - cc
            t1 = -b - np.sqrt(np.maximum(disc, 0.0))
            dist = np.where((disc >= 0.0) & (t1 >= 0.0), t1, np.where(cc < 0.0, 0.0, np.inf))
            np.minimum.at(out, flat[ci], dist)
        if not circ.all():
            pi = np.flatnonzero(~circ)
            owner, erank = expand(self.edge_count[obs[pi]])
            r = pi[owner]
            e = self.edge_off[obs[r]] + erank
            qx, qy = self.edge_a[e, 0] - ox[r], self.edge_a[e, 1] - oy[r]
            ex = self.edge_b[e, 0] - self.edge_a[e, 0]
            ey = self.edge_b[e, 1] - self.edge_a[e, 1]
            rx, ry = dx[r], dy[r]
            den = rx * ey - ry * ex
            safe = np.where(den != 0.0, den, 1.0)
            t = (qx * ey - qy * ex) / safe
            u = (qx * ry - qy * rx) / safe
            hit = (den != 0.0) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
            np.minimum.at(out, flat[r], np.where(hit, t, np.inf))
        np.minimum(out, max_range, out=out)
        return out.reshape(k, rays)
