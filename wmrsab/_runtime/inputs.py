"""What the compiled driver is handed besides the parameters: a path's data d(t) and its position
as piecewise polynomials (`ReferenceData`), and the limit beyond which a state counts as diverged.
The lowest layer of the runtime: it imports only generated.py (for model.json's sizes), so the
engines, the reference and the results can all use it without a circle."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wmrsab._runtime.generated import model_json

BLOWUP = 1e9  # a state beyond this magnitude counts as diverged (as in the compiled driver)
PATH_SHAPES = ("lemniscate", "waypoints", "file")  # shapes the loop follows as a path (path_mode = 1)
DATA_SHAPES = ("waypoints", "file")  # shapes handed to the driver as data d(t)
ND = len(model_json()["reference_data"])  # d: a path's derivatives (driver.c: wmrsab_layout.h)
N_POSITION = len(model_json()["controller"]["generator"]["position_data"])  # [x, y] less the start
PP_ORDER = 5  # coefficients of d's pieces (degree 4: a quintic spline's derivative); driver.c gets it as a flag
POS_ORDER = PP_ORDER + 1  # and of the position's


@dataclass(frozen=True)
class ReferenceData:
    """What a run needs of its reference beyond the parameters: the start posture, and the data
    input d(t) as a piecewise polynomial (no pieces for closed-form shapes)."""

    shape: str
    q0: tuple[float, float, float]
    breaks: np.ndarray = field(default_factory=lambda: np.zeros(1))
    coefs: np.ndarray = field(default_factory=lambda: np.zeros((0, ND, PP_ORDER)))
    pos_coefs: np.ndarray = field(default_factory=lambda: np.zeros((0, N_POSITION, POS_ORDER)))  # less q0
    max_deviation: float | None = None  # waypoints: the path's largest distance from the polygon, m
    polygon: np.ndarray | None = None  # waypoints: the points as given; file: the CSV's (x, y) samples
    closed: bool = False

    def __post_init__(self) -> None:
        # the compiled driver reads these tables by their declared sizes: a mismatch would read past them
        n = len(self.coefs)
        if self.coefs.shape[1:] != (ND, PP_ORDER) or (n and len(self.breaks) != n + 1):
            raise ValueError(f"ReferenceData: {n} pieces need breaks ({n + 1}) and coefs ({n}, {ND}, {PP_ORDER})")
        if n and self.pos_coefs.shape != (n, N_POSITION, POS_ORDER):
            raise ValueError(
                f"ReferenceData: {n} pieces need position pieces ({n}, {N_POSITION}, {POS_ORDER}), "
                f"got {self.pos_coefs.shape}"
            )

    @property
    def n_pieces(self) -> int:
        return len(self.coefs)

    def d(self, ts: np.ndarray) -> np.ndarray:
        """d(t) at the given times, shape (len(ts), ND); zeros for closed-form shapes."""
        return self._values(self.coefs, ts)

    def position(self, ts: np.ndarray) -> np.ndarray:
        """A spline's [x, y](t) less the start q0, shape (len(ts), 2); zeros for closed-form shapes."""
        return self._values(self.pos_coefs, ts)

    def _values(self, coefs: np.ndarray, ts: np.ndarray) -> np.ndarray:
        ts = np.atleast_1d(np.asarray(ts, float))
        if self.n_pieces == 0:
            return np.zeros((len(ts), coefs.shape[1]))
        idx = np.clip(np.searchsorted(self.breaks, ts, side="right") - 1, 0, self.n_pieces - 1)
        u = ts - self.breaks[idx]
        c = coefs[idx]  # (n, components, order), highest power first
        out = c[:, :, 0].copy()
        for k in range(1, c.shape[2]):
            out = out * u[:, None] + c[:, :, k]
        return out
