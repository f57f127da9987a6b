"""The geometry of a waypoint path: the polygon's sides joined by smooth corner blends.

Each corner is cut by a blend whose curvature rises and falls along the arc length as
kappa(s) = (phi / L) b(s / L), b(u) = 140 u^3 (1 - u)^3 (integral 1, zero with its first two
derivatives at both ends), phi the turn at the corner and L the blend's length. The curvature is
then C^2 along the whole path, so the position is C^4: what the kinematic law (22) needs of the
reference (v_ref', w_ref' are third derivatives of the position). The blend is symmetric about the
corner's bisector; it leaves the first side and joins the next one at the same distance from the
corner, and its largest distance from the polygon (at its middle) is proportional to L, so L is
chosen for `reference.corner_deviation`, shortened where two corners would overlap on a side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wmrsab.errors import ScenarioError

MAX_TURN_DEG = 175.0  # a turn closer to a reversal has no blend that fits beside the corner
_GAUSS = np.polynomial.legendre.leggauss(24)  # exact to rounding for the smooth integrands below


def _heading_fraction(u: np.ndarray) -> np.ndarray:
    """B(u) = integral of b from 0 to u: the fraction of the turn made after u L."""
    return u**4 * (35 - 84 * u + 70 * u**2 - 20 * u**3)


def _unit_blend(phi: float, u: np.ndarray) -> np.ndarray:
    """Points at u in [0, 1] of the blend of length 1 that starts at the origin heading along +x
    and turns by phi: the integral of (cos, sin)(phi B) from 0 to u, by Gauss-Legendre quadrature."""
    nodes, weights = _GAUSS
    x = 0.5 * u[:, None] * (nodes[None, :] + 1.0)
    theta = phi * _heading_fraction(x)
    half = 0.5 * u[:, None]
    return np.c_[(half * weights * np.cos(theta)).sum(1), (half * weights * np.sin(theta)).sum(1)]


def _blend_shape(phi: float) -> tuple[float, float]:
    """(a, delta) of the unit blend turning by phi: the distance from the corner at which it leaves
    and joins the sides, and its largest distance from them."""
    end = _unit_blend(phi, np.array([1.0]))[0]
    a = float(end[1] / np.sin(phi))
    mid = _unit_blend(phi, np.linspace(0.0, 1.0, 401))
    corner = np.array([a, 0.0])
    out_dir = np.array([np.cos(phi), np.sin(phi)])
    rel = mid - corner
    gap = np.minimum(np.abs(mid[:, 1]), np.abs(out_dir[0] * rel[:, 1] - out_dir[1] * rel[:, 0]))
    return a, float(gap.max())


@dataclass(frozen=True)
class Corner:
    vertex: np.ndarray
    heading: float  # direction of the incoming side, rad
    turn: float  # signed turn phi, rad
    length: float  # blend length L, m (0: no blend, the sides are collinear)
    cut: float  # distance from the vertex at which the blend leaves and joins the sides, m


@dataclass(frozen=True)
class BlendedPath:
    """The polygon with blended corners, as pieces along the arc length."""

    points: np.ndarray  # the waypoints, as given
    closed: bool
    corners: tuple[Corner, ...]
    pieces: tuple[tuple[str, float, int], ...]  # (kind "line" | "blend", length, index)
    starts: tuple[np.ndarray, ...]  # the start point of each piece
    headings: tuple[float, ...]  # the heading at the start of each piece

    @property
    def length(self) -> float:
        return float(sum(p[1] for p in self.pieces))

    @property
    def shortest_blend(self) -> float:
        lengths = [c.length for c in self.corners if c.length > 0]
        return min(lengths) if lengths else float("inf")

    def at(self, s: np.ndarray) -> np.ndarray:
        """Points at arc lengths s in [0, length], shape (len(s), 2)."""
        s = np.asarray(s, float)
        ends = np.cumsum([p[1] for p in self.pieces])
        which = np.clip(np.searchsorted(ends, s, side="right"), 0, len(self.pieces) - 1)
        out = np.empty((len(s), 2))
        for j, (kind, length, index) in enumerate(self.pieces):
            mask = which == j
            if not mask.any():
                continue
            ds = s[mask] - (ends[j] - length)
            h = self.headings[j]
            rot = np.array([[np.cos(h), -np.sin(h)], [np.sin(h), np.cos(h)]])
            if kind == "line":
                local = np.c_[ds, np.zeros_like(ds)]
            else:
                c = self.corners[index]
                local = c.length * _unit_blend(c.turn, np.clip(ds / c.length, 0.0, 1.0))
            out[mask] = self.starts[j] + local @ rot.T
        return out

    def sides(self) -> np.ndarray:
        """The polygon's sides as segments, shape (k, 2, 2)."""
        pts = np.vstack([self.points, self.points[:1]]) if self.closed else self.points
        return np.stack([pts[:-1], pts[1:]], axis=1)


def deviation(sides: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The distance of each point from the nearest side of the polygon."""
    best = np.full(len(xy), np.inf)
    for a, b in sides:
        ab = b - a
        u = np.clip(((xy - a) @ ab) / float(ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(xy - (a + u[:, None] * ab)).T))
    return best


def blended(points: np.ndarray, closed: bool, corner_deviation: float, where: str) -> BlendedPath:
    """The polygon through the points with every corner blended to cut it by corner_deviation at
    most; a side shared by two corners gives each at most half its length."""
    pts = np.asarray(points, float)
    n = len(pts)
    side_vec = np.roll(pts, -1, axis=0) - pts if closed else np.diff(pts, axis=0)
    side_len = np.hypot(*side_vec.T)
    side_dir = np.arctan2(side_vec[:, 1], side_vec[:, 0])
    # corner k sits between side k - 1 and side k
    corner_ids = range(n) if closed else range(1, n - 1)
    raw = {}
    for k in corner_ids:
        turn = float(np.angle(np.exp(1j * (side_dir[k % len(side_dir)] - side_dir[k - 1]))))
        if abs(np.degrees(turn)) > MAX_TURN_DEG:
            raise ScenarioError(
                f"{where}: the path turns back by {abs(np.degrees(turn)):.1f} deg at point {k}; "
                f"a waypoint path turns by at most {MAX_TURN_DEG:g} deg at a point"
            )
        raw[k] = turn
    corners: dict[int, Corner] = {}
    for k, turn in raw.items():
        if abs(turn) < 1e-9:
            corners[k] = Corner(pts[k], float(side_dir[k - 1]), 0.0, 0.0, 0.0)
            continue
        a1, d1 = _blend_shape(turn)
        room = 0.5 * min(side_len[k - 1], side_len[k % len(side_len)])
        length = min(corner_deviation / d1, room / a1)
        corners[k] = Corner(pts[k], float(side_dir[k - 1]), turn, length, length * a1)
    pieces: list[tuple[str, float, int]] = []
    starts: list[np.ndarray] = []
    headings: list[float] = []
    for j in range(len(side_vec)):
        before = corners.get(j)
        after = corners.get((j + 1) % n) if closed or j + 1 < n - 1 else None
        cut0 = before.cut if before else 0.0
        cut1 = after.cut if after else 0.0
        u = side_vec[j] / side_len[j]
        pieces.append(("line", float(side_len[j] - cut0 - cut1), j))
        starts.append(pts[j] + cut0 * u)
        headings.append(float(side_dir[j]))
        if after is not None and after.length > 0:
            pieces.append(("blend", after.length, (j + 1) % n))
            starts.append(after.vertex - after.cut * u)
            headings.append(float(side_dir[j]))
    ordered = tuple(corners[k] for k in range(n)) if closed else tuple(corners.get(k) for k in range(n))
    full = tuple(c if c is not None else Corner(pts[k], 0.0, 0.0, 0.0, 0.0) for k, c in enumerate(ordered))
    return BlendedPath(pts, closed, full, tuple(pieces), tuple(starts), tuple(headings))
