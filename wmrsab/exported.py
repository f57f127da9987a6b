"""An export folder's controller, called from the loops (software in the loop). Below the loops
and the export command in the import order: it reads an export, it writes none."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError

MARKER = "wmrsab-export.json"  # names a folder as an export (one that exists and is not is refused)
PRECISIONS = {"double": "double", "single": "float"}  # --precision: the C type of wmrsab_real
# the exported step's own guard state, after the controller's and the generator's: the last accepted
# heading (unwrapped: theta is read in any branch) and time (t_k must increase)
GUARD = ("theta_unwrapped", "t_last")
# what wmrsab_step returns (wmrsab_status): on any but ok the state is unchanged and the output zero
STATUSES = (
    ("WMRSAB_OK", "the step ran; apply out.U1, out.U2 until the next period"),
    ("WMRSAB_EVAL_FAILED", "the generated core reported an error"),
    ("WMRSAB_BAD_MEASUREMENT", "x, y, theta, v or w is not finite"),
    ("WMRSAB_BAD_PERIOD", "T_c is not finite or not > 0"),
    ("WMRSAB_BAD_TIME", "t_k is not finite or not after the last accepted step's"),
    ("WMRSAB_BAD_OUTPUT", "a voltage, an error or the next state is not finite (a NaN gain, a blow-up)"),
)


class ExportedController:
    """An export folder's controller, built as a shared library and called per period (software in
    the loop): the interface of the built-in DiscreteController's update, running the exported C
    (wmrsab_init, wmrsab_step, its own reference generator) with the export's own parameters and
    trajectory (params.h, reference.h)."""

    def __init__(self, folder: Path, p: np.ndarray, ref: Any) -> None:
        import ctypes
        import subprocess

        from wmrsab._runtime.generated import model_json

        folder = Path(folder).resolve()  # gcc runs in the folder: every path absolute
        if not (folder / MARKER).is_file():
            raise ScenarioError(f"--controller {folder}: not an export folder (no {MARKER}); run wmrsab export")
        info = read_marker(folder)
        spec = model_json()["controller"]
        gen = spec["generator"]
        self.state_names, self.measured = tuple(spec["state"]), tuple(spec["measured"])
        self.reference, self.outputs = tuple(spec["reference"]), tuple(spec["outputs"])
        real = ctypes.c_double if info["precision"] == "double" else ctypes.c_float
        lib_path = folder / "libwmrsab_controller.so"
        (folder / "sil.c").write_text(SIL_SOURCE)
        cmd = ["gcc", "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib_path), "wmrsab_controller.c", "wmrsab_core.c",
               "sil.c", "-lm"]  # fmt: skip
        try:
            built = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=600)
        except OSError as exc:
            raise WmrsabError(f"--controller {folder}: cannot build it ({exc.strerror or exc})") from None
        if built.returncode:
            first = (built.stderr.strip().splitlines() or ["no output"])[0]
            raise WmrsabError(f"--controller {folder}: the export does not build: {first}")
        lib = self._lib = ctypes.CDLL(str(lib_path))

        def struct(name: str, fields) -> type:
            return type(name, (ctypes.Structure,), {"_fields_": [(f, real) for f in fields]})

        self._carried = gen["carried"]
        self._State = struct("State", (*self.state_names, self._carried, *GUARD))
        Params = struct("Params", p_names())  # the field order of wmrsab_params: model.json's parameters
        ptr = ctypes.POINTER(real)
        Reference = type(
            "Reference", (ctypes.Structure,),
            {"_fields_": [(f, real) for f in gen["start"]]
             + [("n_pieces", ctypes.c_long), ("breaks", ptr), ("d_coefs", ptr), ("pos_coefs", ptr)]},
        )  # fmt: skip
        self._Meas, self._Out = struct("Measurement", self.measured), struct("Output", (*self.outputs, *self.reference))
        self.params, self.ref = Params(), Reference()
        lib.wmrsab_sil_params(ctypes.byref(self.params))
        lib.wmrsab_sil_reference(ctypes.byref(self.ref))
        exported = np.array([getattr(self.params, f) for f in p_names()])
        if len(exported) != len(p) or not np.array_equal(exported, np.asarray(p, real)):
            raise ScenarioError(
                f"--controller {folder}: the export carries other parameters than this scenario; export this scenario"
            )
        if not _same_reference(self.ref, gen["start"], ref, real):
            raise ScenarioError(
                f"--controller {folder}: the export carries another trajectory than this scenario; export this scenario"
            )
        self._init, self._step = lib.wmrsab_init, lib.wmrsab_step
        self._step.restype = ctypes.c_int
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, real, ctypes.c_void_p, real,
                               ctypes.c_void_p]  # fmt: skip
        self._real, self.precision = real, info["precision"]
        self._state, self._m, self._out = self._State(), self._Meas(), self._Out()

    def address(self, symbol: str) -> int:
        """The address of one of the export's functions (for the compiled driver)."""
        import ctypes

        return int(ctypes.cast(getattr(self._lib, symbol), ctypes.c_void_p).value or 0)

    def initial_state(self, x0: dict[str, float]) -> np.ndarray:
        import ctypes

        q0 = (self._real * 3)(x0["x"], x0["y"], x0["theta"])
        self._init(ctypes.byref(self._state), ctypes.byref(self.params), ctypes.byref(self.ref), q0)
        return np.array([getattr(self._state, n) for n in self.state_names], float)

    def update(self, t: float, xc: np.ndarray, m: np.ndarray, T_c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_k, xc_{k+1}, q_ref(t_k)), as DiscreteController.update; the export carries its heading."""
        import ctypes

        for n, v in zip(self.state_names, xc):
            setattr(self._state, n, v)
        for n, v in zip(self.measured, m):
            setattr(self._m, n, v)
        status = self._step(ctypes.byref(self._state), ctypes.byref(self.params), ctypes.byref(self.ref), t,
                            ctypes.byref(self._m), T_c, ctypes.byref(self._out))  # fmt: skip
        if status:
            name, why = STATUSES[status] if 0 < status < len(STATUSES) else (str(status), "unknown status")
            raise WmrsabError(f"the exported controller refused the step at t = {t:.6g} s: {name} ({why})")
        y = np.array([getattr(self._out, n) for n in self.outputs], float)
        q_ref = np.array([getattr(self._out, n) for n in self.reference], float)
        return y, np.array([getattr(self._state, n) for n in self.state_names], float), q_ref


# what ExportedController adds to an export to call it: its parameters and trajectory, and a step
# on arrays for the compiled driver (double precision: the structs are all doubles, in order)
SIL_SOURCE = """#include <math.h>
#include "params.h"
#include "reference.h"
void wmrsab_sil_params(wmrsab_params* p);
void wmrsab_sil_reference(wmrsab_reference* r);
int wmrsab_sil_step(wmrsab_real* state, double t, const wmrsab_real* m, double T_c, wmrsab_real* out);
void wmrsab_sil_params(wmrsab_params* p) { *p = WMRSAB_PARAMS; }
void wmrsab_sil_reference(wmrsab_reference* r) { *r = WMRSAB_REFERENCE; }
/* state: the controller's and the generator's fields (the driver's array). The guard starts from
 * this step's measurement (the analytic plant's heading is unwrapped and its clock increases), so the
 * driver need not carry it; tests/test_export.py checks the guard through wmrsab_step itself. */
int wmrsab_sil_step(wmrsab_real* state, double t, const wmrsab_real* m, double T_c, wmrsab_real* out) {
  wmrsab_state st;
  const wmrsab_measurement* meas = (const wmrsab_measurement*)(const void*)m;
  wmrsab_real* fields = (wmrsab_real*)(void*)&st;
  int i, status;
  for (i = 0; i < WMRSAB_N_STATE + 1; ++i) fields[i] = state[i];
  st.theta_unwrapped = meas->theta;
  st.t_last = -(wmrsab_real)INFINITY;
  status = wmrsab_step(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, (wmrsab_real)t, meas, (wmrsab_real)T_c,
                       (wmrsab_output*)(void*)out);
  for (i = 0; i < WMRSAB_N_STATE + 1; ++i) state[i] = fields[i];
  return status;
}
"""


def read_marker(folder: Path) -> dict[str, Any]:
    """The export's wmrsab-export.json, checked against the build it describes: one line otherwise."""
    where = folder / MARKER
    try:
        info = json.loads(where.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ScenarioError(f"--controller {where}: not readable as JSON ({exc}); export the folder again") from None
    precision = info.get("precision") if isinstance(info, dict) else None
    if precision not in PRECISIONS:
        raise ScenarioError(f"--controller {where}: precision must be 'double' or 'single', got {precision!r}")
    try:
        header = (folder / "wmrsab_controller.h").read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"--controller {folder}: no readable wmrsab_controller.h ({exc})") from None
    if f"typedef {PRECISIONS[precision]} wmrsab_real;" not in header:
        raise ScenarioError(
            f"--controller {where}: says {precision} precision, but wmrsab_controller.h is not a {precision} build"
        )
    return info


def _same_reference(exported: Any, start_names: list[str], ref: Any, real: Any) -> bool:
    """The export's start and path pieces are the scenario's (in the export's precision)."""
    import ctypes

    start = np.array([getattr(exported, n) for n in start_names])
    if not np.array_equal(start, np.asarray(ref.q0, real)) or exported.n_pieces != ref.n_pieces:
        return False
    n = ref.n_pieces
    if n == 0:
        return True

    def table(name: str, size: int) -> np.ndarray:
        return np.ctypeslib.as_array(ctypes.cast(getattr(exported, name), ctypes.POINTER(real)), shape=(size,))

    return all(
        np.array_equal(table(name, a.size), np.asarray(a, real).ravel())
        for name, a in (("breaks", ref.breaks), ("d_coefs", ref.coefs), ("pos_coefs", ref.pos_coefs))
    )


def p_names() -> tuple[str, ...]:
    from wmrsab._runtime.generated import load_model

    return tuple(load_model().params)
