"""What the compiled driver is handed besides the parameters: a path's data d(t) as a piecewise
polynomial (`ReferenceData`), and the limit beyond which a state counts as diverged. The lowest
layer of the runtime: it imports nothing of wmrsab, so the engines, the reference and the results
can all use it without a circle."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BLOWUP = 1e9  # a state beyond this magnitude counts as diverged (as in the compiled driver)
PATH_SHAPES = ("lemniscate", "waypoints", "file")  # shapes the loop follows as a path (path_mode = 1)
DATA_SHAPES = ("waypoints", "file")  # shapes handed to the driver as data d(t)
ND, PP_ORDER = 6, 5  # as in driver.c: d = [x', y', x'', y'', x''', y'''], degree-4 pieces


@dataclass(frozen=True)
class ReferenceData:
    """What a run needs of its reference beyond the parameters: the start posture, and the data
    input d(t) as a piecewise polynomial (no pieces for closed-form shapes)."""

    shape: str
    q0: tuple[float, float, float]
    breaks: np.ndarray = field(default_factory=lambda: np.zeros(1))
    coefs: np.ndarray = field(default_factory=lambda: np.zeros((0, ND, PP_ORDER)))
    max_deviation: float | None = None  # waypoints: the path's largest distance from the polygon, m
    polygon: np.ndarray | None = None  # waypoints: the points as given; file: the CSV's (x, y) samples
    closed: bool = False

    @property
    def n_pieces(self) -> int:
        return len(self.coefs)

    def d(self, ts: np.ndarray) -> np.ndarray:
        """d(t) at the given times, shape (len(ts), 6); zeros for closed-form shapes."""
        ts = np.atleast_1d(np.asarray(ts, float))
        if self.n_pieces == 0:
            return np.zeros((len(ts), ND))
        idx = np.clip(np.searchsorted(self.breaks, ts, side="right") - 1, 0, self.n_pieces - 1)
        u = ts - self.breaks[idx]
        c = self.coefs[idx]  # (n, ND, PP_ORDER)
        out = c[:, :, 0].copy()
        for k in range(1, PP_ORDER):
            out = out * u[:, None] + c[:, :, k]
        return out
