"""Back ends that run a closed loop over the whole horizon: compiled C, or the CasADi VM."""

from __future__ import annotations

import ctypes
import math
import os
import warnings
from dataclasses import dataclass
from functools import cache

import numpy as np

from wmrsab._runtime.compile import compiled_library
from wmrsab._runtime.etd import coefficients, ladder
from wmrsab._runtime.generated import Model, load_model
from wmrsab._runtime.inputs import BLOWUP, ReferenceData
from wmrsab.errors import CompilerUnavailable, StaleGeneratedCode, WmrsabError

_D = ctypes.POINTER(ctypes.c_double)


class Peaks:
    """What a loop's monitor (model.json "monitors") saw at every accepted step, carried across
    chunked calls: peak |m| and the time spent with m > 0, per name."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.values = np.zeros(2 * len(names))  # driver.c struct Monitor: [peak, time] per name

    def peak(self, name: str) -> float:
        return float(self.values[2 * self.names.index(name)])

    def time_above(self, name: str) -> float:
        return float(self.values[2 * self.names.index(name) + 1])

    def summary(self, demand: tuple[float, float, float] | None = None) -> dict[str, float]:
        """The run's actuator and traction figures from what was watched (the names of
        derive/closed_loop.py MONITOR_NAMES); demand: the sampled loop's (peak |U1_raw|, |U2_raw|,
        time above U_max) over its updates, which its plant's monitor cannot see."""
        have = set(self.names)
        out: dict[str, float] = {}
        if demand is not None:
            out["peak_abs_U"], out["time_above_U_max"] = max(demand[:2]), demand[2]
        elif {"U1_raw", "U2_raw", "U_raw_over"} <= have:
            out["peak_abs_U"] = max(self.peak("U1_raw"), self.peak("U2_raw"))
            out["time_above_U_max"] = self.time_above("U_raw_over")
        if {"U1", "U2"} <= have:
            out["peak_abs_U_applied"] = max(self.peak("U1"), self.peak("U2"))
        if {"i1", "i2"} <= have:
            out["peak_abs_I"] = max(self.peak("i1"), self.peak("i2"))
        if {"mu_required", "mu_over", "castor_lift", "wheel_lift"} <= have:
            out["peak_mu_required"] = self.peak("mu_required")
            out["time_above_mu"] = self.time_above("mu_over")
            out["time_castor_lift"] = self.time_above("castor_lift")
            out["time_wheel_lift"] = self.time_above("wheel_lift")
        return out

    def add(self, m: np.ndarray, h: float) -> None:
        """One evaluation m after a step of length h (as driver.c monitor_at)."""
        a = np.abs(m)
        peaks = self.values[0::2]
        self.values[0::2] = np.where(np.isnan(a) | (a > peaks), a, peaks)
        self.values[1::2] += np.where(m > 0, h, 0.0)


@dataclass(frozen=True)
class RawRun:
    states: np.ndarray  # (n_done + 1, nx)
    completed: bool
    bad_step: int  # index of the failing step, -1 when completed


@dataclass(frozen=True)
class Adaptive:
    """The error-controlled run's settings (fixed for a run)."""

    h_max: float
    levels: int
    rtol: float
    atol: float
    tol_scale: np.ndarray | None = None  # per state: its tolerances as a fraction of rtol and atol (None: 1)

    def scale_for(self, nx: int) -> np.ndarray:
        return np.ones(nx) if self.tol_scale is None else np.ascontiguousarray(self.tol_scale, float)


@dataclass
class StepStats:
    """What an error-controlled run did, carried across its chunked calls and filled by the engines
    (as diffrax's Solution.stats): the current level, the step counts, the smallest step, where it
    failed."""

    level: int = -1  # current step level (-1: start at the middle of the ladder)
    accepted: int = 0
    rejected: int = 0
    h_smallest: float = float("inf")
    t_fail: float = float("nan")
    forced: int = 0  # steps at the smallest size accepted above tolerance (the step floor)
    trace: list[tuple[float, float]] | None = None  # the VM mirror appends (t, h) of each accepted step
    peaks: Peaks | None = None  # the monitor's peaks, when watched

    def start_level(self, levels: int) -> int:
        return levels // 2 if self.level < 0 else self.level


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


def _pp(ref: ReferenceData) -> tuple[np.ndarray, np.ndarray]:
    """The reference's piecewise polynomial as contiguous arrays for the driver (a dummy when empty)."""
    if ref.n_pieces == 0:
        return np.zeros(1), np.zeros(1)
    return np.ascontiguousarray(ref.breaks, float), np.ascontiguousarray(ref.coefs, float)


def _pp_position(ref: ReferenceData) -> np.ndarray:
    """The path's position pieces as a contiguous array for the driver's reference generator (a
    dummy when empty), beside _pp's breaks."""
    return np.ascontiguousarray(ref.pos_coefs, float) if ref.n_pieces else np.zeros(1)


class _Engine:
    def __init__(self, model: Model) -> None:
        self.model = model
        self._stiff: dict = {}

    def check_sizes(self, variant: str, x: np.ndarray, p: np.ndarray) -> None:
        """Refuse arrays whose sizes differ from the loop's in model.json before any C call."""
        loop = self.model.layout(variant)
        nx, npar = len(loop["state"]), len(loop["params"])
        if len(x) != nx or len(p) != npar:
            raise WmrsabError(
                f"loop {variant}: state of size {len(x)} and parameters of size {len(p)} given, model.json has {nx} and {npar}"
            )

    def linear_part(self, variant: str, p: np.ndarray, ref: ReferenceData) -> np.ndarray:
        if variant not in self._stiff:
            import casadi as ca

            self._stiff[variant] = ca.Function.load(str(self.model.root / "casadi" / f"stiff_{variant}.casadi"))
        return np.asarray(self._stiff[variant](p, ref.d(np.zeros(1))[0]), float)

    def step_coefficients(self, variant: str, p: np.ndarray, h: float, ref: ReferenceData) -> np.ndarray:
        """The linear part L(p, d(0)) of the step and its phi matrices for this h (one call per run)."""
        return np.ascontiguousarray(coefficients(self.linear_part(variant, p, ref), h))

    def step_ladder(self, variant: str, p: np.ndarray, ref: ReferenceData, a: Adaptive) -> np.ndarray:
        """The coefficient rows for h_max / 2^k, k = 0..levels."""
        return np.ascontiguousarray(ladder(self.linear_part(variant, p, ref), a.h_max, a.levels))


class CompiledEngine(_Engine):
    name = "compiled"

    def __init__(self, model: Model) -> None:
        super().__init__(model)
        path = compiled_library(model.root)
        try:
            self.lib = ctypes.CDLL(str(path))
        except OSError as exc:  # e.g. a damaged library whose hash file was rewritten to match it
            raise StaleGeneratedCode(
                f"the compiled library {path} cannot be loaded ({exc}); delete {path.parent} to rebuild it"
            ) from None
        for v in model.loops:
            run = getattr(self.lib, f"wmrsab_run_{v}")
            run.restype = ctypes.c_long
            run.argtypes = [
                ctypes.c_int,
                _D,
                _D,
                _D,
                ctypes.c_long,
                _D,
                _D,
                ctypes.c_double,
                ctypes.c_double,
                ctypes.c_long,
                ctypes.c_long,
                _D,
                ctypes.POINTER(ctypes.c_long),
                _D,
            ]
            ad = getattr(self.lib, f"wmrsab_run_adaptive_{v}")
            ad.restype = ctypes.c_long
            ad.argtypes = [
                ctypes.c_int, _D, _D, _D, ctypes.c_long, ctypes.c_int, ctypes.c_long, _D, _D,
                ctypes.c_double, ctypes.c_double, ctypes.c_long, ctypes.c_long, ctypes.c_double, ctypes.c_double,
                _D, _D, ctypes.POINTER(ctypes.c_int), _D, _D,
            ]  # fmt: skip
            stiff = getattr(self.lib, f"wmrsab_stiff_{v}")
            stiff.restype = ctypes.c_long
            stiff.argtypes = [_D, _D, _D, ctypes.c_long]
            out = getattr(self.lib, f"wmrsab_outputs_{v}")
            out.restype = ctypes.c_int
            out.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_long, _D, _D, _D, ctypes.c_long, _D, _D, _D]

    def linear_part(self, variant: str, p: np.ndarray, ref: ReferenceData) -> np.ndarray:
        cap = len(self.model.state) ** 2
        L = np.empty(cap)
        p = np.ascontiguousarray(p, float)
        d0 = np.ascontiguousarray(ref.d(np.zeros(1))[0], float)
        n = getattr(self.lib, f"wmrsab_stiff_{variant}")(_ptr(p), _ptr(d0), _ptr(L), cap)
        if n < 0:
            raise WmrsabError(f"the compiled linear part of loop {variant} failed (out of memory?)")
        return L[: n * n].reshape((n, n), order="F")

    def _buffers(self, variant: str, x0: np.ndarray, p: np.ndarray, n_out: int, ref: ReferenceData):
        """Checked, contiguous inputs and the output array of one driver call."""
        self.check_sizes(variant, x0, p)
        out = np.full((n_out + 1, len(x0)), np.nan)
        return out, np.ascontiguousarray(x0, float), np.ascontiguousarray(p, float), *_pp(ref)

    def run(
        self, variant: str, x0: np.ndarray, p: np.ndarray, t0: float, h: float, n_out: int, sub: int,
        ref: ReferenceData, peaks: Peaks | None = None,
    ) -> RawRun:  # fmt: skip
        out, x0, p, br, cf = self._buffers(variant, x0, p, n_out, ref)
        c = self.step_coefficients(variant, p, h, ref)
        bad = ctypes.c_long(-1)
        done = getattr(self.lib, f"wmrsab_run_{variant}")(
            len(x0), _ptr(x0), _ptr(p), _ptr(c), ref.n_pieces, _ptr(br), _ptr(cf), t0, h, n_out, sub, _ptr(out),
            ctypes.byref(bad), None if peaks is None else _ptr(peaks.values),
        )  # fmt: skip
        if done < 0:
            raise WmrsabError("the compiled driver could not allocate its work memory")
        return RawRun(out[: done + 1], done == n_out, int(bad.value))

    def run_adaptive(
        self, variant: str, x0: np.ndarray, p: np.ndarray, c: np.ndarray, t0: float, n_out: int, sub: int,
        ref: ReferenceData, a: Adaptive, stats: StepStats,
    ) -> RawRun:  # fmt: skip
        """n_out samples, each `sub` steps of h_max long, with error-controlled steps (updates stats)."""
        out, x0, p, br, cf = self._buffers(variant, x0, p, n_out, ref)
        scale = a.scale_for(len(x0))
        level = ctypes.c_int(stats.start_level(a.levels))
        info = np.array([0.0, 0.0, np.inf, np.nan, 0.0])  # accepted, rejected, smallest h, t_fail, forced
        done = getattr(self.lib, f"wmrsab_run_adaptive_{variant}")(
            len(x0), _ptr(x0), _ptr(p), _ptr(c), c.shape[1], a.levels, ref.n_pieces, _ptr(br), _ptr(cf), t0, a.h_max,
            n_out, sub, a.rtol, a.atol, _ptr(scale), _ptr(out), ctypes.byref(level), _ptr(info),
            None if stats.peaks is None else _ptr(stats.peaks.values),
        )  # fmt: skip
        if done < 0:
            raise WmrsabError("the compiled driver could not allocate its work memory")
        stats.level, stats.accepted = level.value, stats.accepted + int(info[0])
        stats.rejected, stats.h_smallest = stats.rejected + int(info[1]), min(stats.h_smallest, float(info[2]))
        stats.t_fail, stats.forced = float(info[3]), stats.forced + int(info[4])
        return RawRun(out[: done + 1], done == n_out, -1)

    def outputs(self, variant: str, ts: np.ndarray, xs: np.ndarray, p: np.ndarray, ref: ReferenceData) -> np.ndarray:
        ny = len(self.model.layout(variant)["outputs"])
        ys = np.empty((len(ts), ny))
        ts = np.ascontiguousarray(ts, float)
        xs = np.ascontiguousarray(xs, float)
        p = np.ascontiguousarray(p, float)
        self.check_sizes(variant, xs[0] if len(xs) else np.zeros(0), p)
        br, cf = _pp(ref)
        flag = getattr(self.lib, f"wmrsab_outputs_{variant}")(
            xs.shape[1], ny, len(ts), _ptr(ts), _ptr(xs), _ptr(p), ref.n_pieces, _ptr(br), _ptr(cf), _ptr(ys)
        )
        if flag:
            raise RuntimeError("evaluating outputs failed")
        return ys


class VMEngine(_Engine):
    """The same loop on the CasADi virtual machine (no compiler needed; slower)."""

    name = "casadi-vm"

    def __init__(self, model: Model) -> None:
        import casadi as ca

        super().__init__(model)
        self._step = {v: ca.Function.load(str(model.root / "casadi" / f"step_{v}.casadi")) for v in model.loops}
        self._out = {v: ca.Function.load(str(model.root / "casadi" / f"outputs_{v}.casadi")) for v in model.loops}
        self._mon = {v: ca.Function.load(str(model.root / "casadi" / f"monitor_{v}.casadi")) for v in model.loops}
        self._acc: dict = {}

    def _watch(self, variant: str, peaks: Peaks | None, ts: np.ndarray, xs: np.ndarray, p, ref, h: float) -> None:
        """The monitor at the states xs (columns) at times ts, each after a step of length h."""
        if peaks is None or len(ts) == 0:
            return
        m = np.asarray(self._mon[variant].map(len(ts))(ts.reshape(1, -1), xs, p, ref.d(ts).T), float)
        for j in range(m.shape[1]):
            peaks.add(m[:, j], h)

    def run(
        self, variant: str, x0: np.ndarray, p: np.ndarray, t0: float, h: float, n_out: int, sub: int,
        ref: ReferenceData, peaks: Peaks | None = None,
    ) -> RawRun:  # fmt: skip
        self._watch(variant, peaks, np.array([t0]), np.asarray(x0, float).reshape(-1, 1), p, ref, 0.0)
        key = (variant, sub)
        if key not in self._acc:
            self._acc[key] = self._step[variant].mapaccum("acc", sub, [1], [0])
        acc = self._acc[key]
        xs = [np.asarray(x0, float)]
        x = xs[0]
        offsets = np.arange(sub) * h
        c = self.step_coefficients(variant, p, h, ref)
        for k in range(n_out):
            ts = t0 + k * sub * h + offsets
            d = np.hstack([ref.d(ts), ref.d(ts + h / 2), ref.d(ts + h)]).T  # (18, sub): t, t + h/2, t + h
            block = np.asarray(acc(ts, x, h, p, c, d, 0.0)[0])  # the sign at every stage, as compiled
            bad = ~np.all(np.isfinite(block) & (np.abs(block) <= BLOWUP), axis=0)
            if bad.any():
                first = int(np.argmax(bad))
                self._watch(variant, peaks, ts[:first] + h, block[:, :first], p, ref, h)
                return RawRun(np.array(xs), False, k * sub + first)
            self._watch(variant, peaks, ts + h, block, p, ref, h)
            x = block[:, -1]
            xs.append(x)
        return RawRun(np.array(xs), True, -1)

    def run_adaptive(
        self, variant: str, x0: np.ndarray, p: np.ndarray, c: np.ndarray, t0: float, n_out: int, sub: int,
        ref: ReferenceData, a: Adaptive, stats: StepStats,
    ) -> RawRun:  # fmt: skip
        """The compiled driver's error-controlled loop, step by step on the VM (same rules, see driver.c)."""
        step = self._step[variant]
        unit = 1 << a.levels
        h_min = a.h_max / unit
        per_sample = unit * sub
        pos, lv = 0, stats.start_level(a.levels)
        x = np.asarray(x0, float)
        xs = [x]
        scale = a.scale_for(len(x))
        self._watch(variant, stats.peaks, np.array([t0]), x.reshape(-1, 1), p, ref, 0.0)
        for k in range(1, n_out + 1):
            end = per_sample * k
            while pos < end:
                length = 1 << (a.levels - lv)
                while pos % length:  # not aligned for this level (end is aligned for all), as in driver.c
                    lv, length = lv + 1, length >> 1
                h = h_min * length
                t = t0 + h_min * pos
                d = np.concatenate([ref.d(np.array([tt]))[0] for tt in (t, t + h / 2, t + h)])
                xn, er = (np.asarray(v).ravel() for v in step(t, x, h, p, c[lv], d, 1.0))  # sign held
                with np.errstate(invalid="ignore", divide="ignore"):
                    en = float(np.max(np.abs(er) / ((a.atol + a.rtol * np.maximum(np.abs(x), np.abs(xn))) * scale)))
                if math.isnan(en):  # a rejection, as in driver.c
                    en = np.inf
                if en > 1.0 and lv >= a.levels:  # the step floor, as in driver.c
                    stats.forced += 1
                    en = 1.0
                if en <= 1.0:
                    if not np.all(np.isfinite(xn) & (np.abs(xn) <= BLOWUP)):
                        stats.level, stats.t_fail = lv, t
                        return RawRun(np.array(xs), False, -1)
                    x, pos = xn, pos + length
                    self._watch(variant, stats.peaks, np.array([t + h]), x.reshape(-1, 1), p, ref, h)
                    stats.accepted += 1
                    if stats.trace is not None:
                        stats.trace.append((t, h))
                    stats.h_smallest = min(stats.h_smallest, h)
                    if en < 0.0625 and lv > 0:
                        lv -= 1
                else:
                    stats.rejected += 1
                    lv += 2 if en > 64.0 and lv + 1 < a.levels else 1
            xs.append(x)
        stats.level = lv
        return RawRun(np.array(xs), True, -1)

    def outputs(self, variant: str, ts: np.ndarray, xs: np.ndarray, p: np.ndarray, ref: ReferenceData) -> np.ndarray:
        f = self._out[variant].map(len(ts))
        return np.asarray(f(ts.reshape(1, -1), xs.T, p, ref.d(ts).T)).T


ENGINES = ("auto", "compiled", "vm")


@cache
def engine(kind: str = "auto") -> CompiledEngine | VMEngine:
    """The compiled engine; with no working C compiler, the VM after one clear warning."""
    if kind not in ENGINES:
        raise WmrsabError(f"unknown back end {kind!r} (known: {', '.join(ENGINES)})")
    model = load_model()
    if kind == "vm":
        return VMEngine(model)
    try:
        return CompiledEngine(model)
    except CompilerUnavailable as exc:
        if kind == "compiled":
            raise
        if os.environ.get("WMRSAB_VM_WARNED") != "1":  # a sweep warns once in its parent, not per worker
            warnings.warn(f"{exc}; running on the CasADi virtual machine (much slower)", RuntimeWarning, stacklevel=2)
        return VMEngine(model)
