"""The reference trajectory of a scenario: its start posture and, for paths given as data, the spline.

Shapes (`[reference] shape`): "circle" and "line" (constant v_ref, w_ref), "lemniscate" (the
figure-eight in closed form, evaluated in the generated code), "waypoints" and "file" (a quintic
spline x(t), y(t), C^4, handed to the compiled driver as a piecewise polynomial of its first three
derivatives, so the loop's v_ref', w_ref' are the spline's own exact derivatives). Nothing here is
compiled: a new trajectory never recompiles.
"""

from __future__ import annotations

import csv
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab._runtime.inputs import DATA_SHAPES, N_POSITION, ND, PATH_SHAPES, POS_ORDER, PP_ORDER, ReferenceData
from wmrsab.errors import ScenarioError

__all__ = [
    "DATA_SHAPES",
    "ND",
    "PATH_SHAPES",
    "PP_ORDER",
    "ReferenceData",
    "build",
    "feasibility",
    "speeds",
    "trajectory",
]

SPLINE_DEGREE = 5
RESAMPLE_STEP = 0.05  # m: the arc-length spacing at which a waypoint path is resampled, at most
BLEND_SAMPLES = 16  # and at least this many samples along the shortest corner blend
DEVIATION_SLACK = 0.01  # the spline fit may add 1 % to the blend's own cut before it is reported
MAX_COORDINATE = 1e7  # m: waypoints beyond this are a unit error, and their arc lengths lose precision
MAX_PATH_PIECES = 2_000_000  # spline pieces over all laps (about 0.5 GB); --allow-large lifts it
FEASIBILITY_POINTS = 20_000  # at most this many points along the reference for its demands


def _pieces(spl_x, spl_y, lo: float, hi: float, scale: float = 1.0, shift: float = 0.0):
    """Breaks, d-coefficients and position coefficients of the splines x(s), y(s) on [lo, hi], in
    t = (s - lo) / scale + shift (the position's pieces as they are: the caller subtracts the start)."""
    from scipy.interpolate import PPoly

    px, py = PPoly.from_spline(spl_x), PPoly.from_spline(spl_y)
    keep = (np.diff(px.x) > 0) & (px.x[:-1] >= lo - 1e-12) & (px.x[1:] <= hi + 1e-12)
    starts = px.x[:-1][keep]
    coefs = np.zeros((int(keep.sum()), ND, PP_ORDER))
    pos = np.zeros((int(keep.sum()), N_POSITION, POS_ORDER))
    parts = [
        (coefs, j, pp, order) for j, (pp, order) in enumerate([(px, 1), (py, 1), (px, 2), (py, 2), (px, 3), (py, 3)])
    ]
    parts += [(pos, 0, px, 0), (pos, 1, py, 0)]
    for out, j, pp, order in parts:
        c = (pp.derivative(order) if order else pp).c[:, keep]  # (degree - order + 1, n), highest power first, in s
        deg = c.shape[0] - 1
        # in t: (s - s_i) = scale (t - t_i), and d/dt = scale^order d/ds
        powers = scale ** (deg - np.arange(deg + 1) + order)
        out[:, j, out.shape[2] - deg - 1 :] = (c * powers[:, None]).T
    breaks = np.append((starts - lo) / scale + shift, (hi - lo) / scale + shift)
    return breaks, coefs, pos


def _less_start(pos: np.ndarray, q0: tuple[float, float, float]) -> np.ndarray:
    """The position's pieces less the start: the reference generator adds q0 itself."""
    out = pos.copy()
    out[:, :, -1] -= np.asarray(q0[:N_POSITION])
    return out


def _check_speed(ref: ReferenceData, T: float, where: str) -> None:
    ts = np.linspace(0.0, T, min(max(2001, int(T / 0.01) + 1), 200_001))
    d = ref.d(ts)
    v = np.hypot(d[:, 0], d[:, 1])
    if not np.all(np.isfinite(v)):
        raise ScenarioError(f"{where}: the reference is not finite at t = {ts[~np.isfinite(v)][0]:.4g} s")
    bad = np.flatnonzero(v <= 1e-6)
    if len(bad):
        raise ScenarioError(
            f"{where}: v_ref drops to {v[bad[0]]:.3g} m/s at t = {ts[bad[0]]:.4g} s; the kinematic law (22) needs v_ref > 0"
        )


def _spline(s: np.ndarray, pts: np.ndarray, periodic: bool):
    from scipy.interpolate import make_interp_spline

    bc = "periodic" if periodic else None
    return (
        make_interp_spline(s, pts[:, 0], k=SPLINE_DEGREE, bc_type=bc),
        make_interp_spline(s, pts[:, 1], k=SPLINE_DEGREE, bc_type=bc),
    )


def _waypoints(ref: Any, T: float) -> ReferenceData:
    from wmrsab.waypoints import blended, deviation

    pts = np.array(ref.points, float)
    where = "reference.points"
    if len(pts) < 3:
        raise ScenarioError(f"{where}: a waypoint path needs at least 3 points, got {len(pts)}")
    if ref.closed and np.hypot(*(pts[-1] - pts[0])) <= 1e-9:
        raise ScenarioError(
            f"{where}: the last point repeats the first; a closed path returns to its first point by itself "
            f"(drop point {len(pts) - 1})"
        )
    if np.max(np.abs(pts)) > MAX_COORDINATE:
        k = int(np.argmax(np.max(np.abs(pts), axis=1)))
        raise ScenarioError(f"{where}[{k}]: coordinates must be within ±{MAX_COORDINATE:g} m, got {list(pts[k])}")
    ring = np.vstack([pts, pts[:1]]) if ref.closed else pts
    seg = np.hypot(*np.diff(ring, axis=0).T)
    if np.any(seg <= 1e-9):
        k = int(np.argmax(seg <= 1e-9))
        raise ScenarioError(f"{where}: points {k} and {(k + 1) % len(pts)} coincide")
    # the polygon with blended corners (C^4, waypoints.py), sampled at equal arc length, fitted by a
    # quintic spline: the compiled driver evaluates that spline's derivatives
    path = blended(pts, ref.closed, ref.corner_deviation, where)
    length = path.length
    step = min(RESAMPLE_STEP, path.shortest_blend / BLEND_SAMPLES)
    n = max(math.ceil(length / step), 4 * len(pts))
    laps = max(1, math.ceil(ref.speed * T / length + 1e-9) + 1) if ref.closed else 1
    pieces = n * laps
    if pieces > MAX_PATH_PIECES and os.environ.get("WMRSAB_ALLOW_LARGE") != "1":
        raise ScenarioError(
            f"{where}: the path needs {_count(n)} spline pieces x {_count(laps)} laps = {pieces:.3g}, over the limit of "
            f"{MAX_PATH_PIECES:.3g} (a path {length:.3g} m long at speed * T = {ref.speed * T:.3g} m; "
            "set WMRSAB_ALLOW_LARGE=1 or pass --allow-large to run it anyway)"
        )
    s = np.linspace(0.0, length, n + 1)
    samples = path.at(s)
    if ref.closed:
        samples[-1] = samples[0]
    sx, sy = _spline(s, samples, periodic=ref.closed)
    need = ref.speed * T
    if not ref.closed and length < need:
        raise ScenarioError(
            f"{where}: the open path is {length:.4g} m long but speed * T = {need:.4g} m (set closed = true, "
            "add points or lower reference.speed)"
        )
    fine = np.linspace(0.0, length, 8 * n + 1)
    gap = float(deviation(path.sides(), np.c_[sx(fine), sy(fine)]).max())
    if gap > ref.corner_deviation * (1 + DEVIATION_SLACK):
        warnings.warn(
            f"{where}: the path leaves the polygon by up to {gap:.3g} m, more than reference.corner_deviation = "
            f"{ref.corner_deviation:g} m",
            RuntimeWarning,
            stacklevel=3,
        )
    parts = [_pieces(sx, sy, 0.0, length, scale=ref.speed, shift=lap * length / ref.speed) for lap in range(laps)]
    breaks = np.concatenate([b[:-1] for b, _, _ in parts] + [parts[-1][0][-1:]])
    coefs = np.concatenate([c for _, c, _ in parts])
    pos = np.concatenate([p for _, _, p in parts])
    d0 = np.array([float(sx(0.0, 1)), float(sy(0.0, 1))])
    q0 = (float(samples[0, 0]), float(samples[0, 1]), math.atan2(d0[1], d0[0]))
    out = ReferenceData(
        "waypoints", q0, breaks, coefs, _less_start(pos, q0), max_deviation=gap, polygon=pts, closed=bool(ref.closed)
    )
    _check_speed(out, T, where)
    return out


def read_path_csv(path: Path) -> np.ndarray:
    """The rows (t, x, y) of a CSV with the header t,x,y; any fault is one line naming file and row."""
    try:
        found = path.is_file()
    except OSError as exc:  # a name over the system's limit, a symlink loop
        raise ScenarioError(f"reference.path: {path}: {exc.strerror or exc}") from None
    if not found:
        raise ScenarioError(f"reference.path: no such file {path}")
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:  # a byte order mark is not part of the header
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ScenarioError(f"reference.path: {path}: unreadable ({exc})") from None
    if not rows or [c.strip() for c in rows[0]] != ["t", "x", "y"]:
        raise ScenarioError(f"reference.path: {path}: the first line must be the header t,x,y")
    data = []
    for k, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != 3:
            raise ScenarioError(f"reference.path: {path}: row {k}: expected 3 values t,x,y, got {len(row)}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise ScenarioError(f"reference.path: {path}: row {k}: not a number: {','.join(row)}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ScenarioError(f"reference.path: {path}: row {k}: non-finite value")
        data.append(vals)
    if len(data) < SPLINE_DEGREE + 1:
        raise ScenarioError(f"reference.path: {path}: needs at least {SPLINE_DEGREE + 1} rows, got {len(data)}")
    arr = np.array(data)
    steps = np.diff(arr[:, 0])
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise ScenarioError(f"reference.path: {path}: row {k + 3}: times must increase (t = {arr[k + 1, 0]:g})")
    return arr


def _file(ref: Any, T: float) -> ReferenceData:
    if not ref.path:
        raise ScenarioError("reference.path: shape 'file' needs a CSV path")
    path = Path(ref.path)
    arr = read_path_csv(path)
    t = arr[:, 0]
    if t[0] > 0 or t[-1] < T:
        raise ScenarioError(
            f"reference.path: {path}: the rows cover t = {t[0]:g}..{t[-1]:g} s, the run needs 0..{T:g} s"
        )
    sx, sy = _spline(t, arr[:, 1:], periodic=False)
    breaks, coefs, pos = _pieces(sx, sy, t[0], t[-1], scale=1.0, shift=t[0])
    d0 = np.array([float(sx(0.0, 1)), float(sy(0.0, 1))])
    q0 = (float(sx(0.0)), float(sy(0.0)), math.atan2(d0[1], d0[0]))
    out = ReferenceData("file", q0, breaks, coefs, _less_start(pos, q0), polygon=arr[:, 1:])
    _check_speed(out, T, f"reference.path: {path}")
    return out


def _count(n: int) -> str:
    """A count for a message: digits when short, else three significant figures (a 1e-300 corner
    deviation asks for a 300-digit number of pieces)."""
    return f"{n:,}" if n < 10**9 else f"{float(n):.3g}"


def build(sc: Any) -> ReferenceData:
    """The reference of a scenario, validated over [0, T]."""
    ref, T = sc.reference, sc.simulation.T
    if ref.shape in ("circle", "line"):
        if ref.v_ref <= 0:
            raise ScenarioError(
                f"reference.v_ref: must be > 0 (the kinematic law (22) needs v_ref > 0), got {ref.v_ref}"
            )
        return ReferenceData(ref.shape, tuple(ref.q0))
    if ref.shape == "lemniscate":
        cx, cy = ref.center
        # v = Omega sqrt(A^2 cos^2(Omega t) + B^2 cos^2(2 Omega t)) >= 0.66 Omega min(A, B) (0.661 at
        # A = B, measured on 2e6 points of a period), and the posture must stay finite
        slowest = 0.66 * ref.Omega * min(ref.A, ref.B)
        if not slowest > 1e-6:
            raise ScenarioError(
                f"reference.Omega: the figure-eight's v_ref drops to about {slowest:.3g} m/s (0.66 Omega min(A, B)); "
                "the kinematic law (22) needs v_ref > 0 (raise Omega, A or B)"
            )
        if not max(abs(cx), abs(cy), ref.A, ref.B) <= MAX_COORDINATE:
            raise ScenarioError(
                f"reference: the figure-eight's centre and amplitudes must be within ±{MAX_COORDINATE:g} m"
            )
        return ReferenceData("lemniscate", (cx, cy, math.atan2(ref.B, ref.A)))
    if ref.shape == "waypoints":
        return _waypoints(ref, T)
    return _file(ref, T)


def _generated(name: str):
    import casadi as ca

    from wmrsab._runtime.generated import load_model

    return ca.Function.load(str(load_model().root / "casadi" / f"{name}.casadi"))


def speeds(sc: Any, ref: ReferenceData, ts: np.ndarray) -> np.ndarray:
    """r = [v_ref, w_ref, v_ref', w_ref'] at the given times (generated `reference`), shape (n, 4)."""
    from wmrsab.parameters import parameter_vector

    ts = np.asarray(ts, float)
    f = _generated("reference").map(len(ts))
    r, _ = f(ts.reshape(1, -1), np.zeros((1, len(ts))), parameter_vector(sc), ref.d(ts).T)
    return np.asarray(r, float).T


def trajectory(sc: Any, ref: ReferenceData, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference robot (10) from ref.q0 at t = k dt, k = 0..n, by classical RK4 on the generated
    speeds: (q_ref, shape (n + 1, 3); r, shape (n + 1, 4))."""
    half = speeds(sc, ref, 0.5 * dt * np.arange(2 * n + 1))
    q = np.empty((n + 1, 3))
    q[0] = ref.q0

    def rate(qk: np.ndarray, rk: np.ndarray) -> np.ndarray:
        return np.array([rk[0] * math.cos(qk[2]), rk[0] * math.sin(qk[2]), rk[1]])

    for k in range(n):
        r0, r1, r2 = half[2 * k], half[2 * k + 1], half[2 * k + 2]
        k1 = rate(q[k], r0)
        k2 = rate(q[k] + 0.5 * dt * k1, r1)
        k3 = rate(q[k] + 0.5 * dt * k2, r1)
        k4 = rate(q[k] + dt * k3, r2)
        q[k + 1] = q[k] + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return q, half[::2]


def feasibility(sc: Any, ref: ReferenceData | None = None) -> dict[str, Any]:
    """What tracking the reference exactly would demand of the robot, undisturbed: peak v_ref, w_ref,
    wheel speeds, armature currents and motor voltages (the plant's inverse dynamics along the
    reference, L I' left out), against U_max."""
    from wmrsab._runtime.generated import load_model
    from wmrsab.parameters import parameter_vector

    ref = ref or build(sc)
    sim = sc.simulation
    n = max(1, min(round(sim.T / sim.sample), FEASIBILITY_POINTS))
    q, r = trajectory(sc, ref, sim.T / n, n)
    model = load_model()
    f = _generated(f"inverse_dynamics_{sim.variant}").map(n + 1)
    pp = parameter_vector(sc, model, names=model.plant_params)
    U, current, phidot = (np.asarray(a, float) for a in f(q[:, 2].reshape(1, -1), r[:, :2].T, r[:, 2:].T, pp))
    peak_U = float(np.max(np.abs(U)))
    return {
        "peak_v_ref": float(np.max(r[:, 0])),
        "min_v_ref": float(np.min(r[:, 0])),
        "peak_abs_w_ref": float(np.max(np.abs(r[:, 1]))),
        "peak_abs_wheel_speed": float(np.max(np.abs(phidot))),
        "peak_abs_I_needed": float(np.max(np.abs(current))),
        "peak_abs_U_needed": peak_U,
        "U_max": float(sc.motor.U_max),
        "reference_exceeds_U_max": bool(peak_U > sc.motor.U_max),
    }
