"""An export folder's controller, called from the loops (software in the loop). Below the loops
and the export command in the import order: it reads an export, it writes none."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ControllerFolderError, WmrsabError
from wmrsab.readback import Shape, read_json

MARKER = "wmrsab-export.json"  # names a folder as an export (one that exists and is not is refused)
PRECISIONS = {"double": "double", "single": "float"}  # --precision: the C type of wmrsab_real
# the exported step's own state, after the controller's and the generator's: the last accepted heading
# (theta is read in any branch), what keeps float exact for hours (the arc and the whole turns taken
# out of the growing states, and the clock within the reference's period, each with its compensation),
# then the counters (the last accepted step k: k must increase)
GUARD = ("theta_unwrapped", "arc_base", "arc_base_lo", "turns", "tau", "tau_lo")
COUNTERS = (("k_last", "unsigned long"), ("started", "int"))


def compensations(state: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The compensation of each controller state (a compensated sum: what the state cannot hold),
    after GUARD in wmrsab_state."""
    return tuple(f"{n}_lo" for n in state)


def state_reals(spec: dict) -> tuple[str, ...]:
    """wmrsab_state's real fields, in order (COUNTERS follow them): the controller's state, the
    generator's last heading, GUARD, and each state's compensation. spec: model.json's controller."""
    return (*spec["state"], spec["generator"]["carried"], *GUARD, *compensations(spec["state"]))


class StepRefused(WmrsabError):
    """An exported step returned a refusal (a wmrsab_status other than WMRSAB_OK)."""


def refusal(who: str, status: int, t: float) -> StepRefused:
    """The one-line error for a refused step: the status's name and why."""
    name, why = STATUSES[status] if 0 < status < len(STATUSES) else (str(status), "unknown status")
    return StepRefused(f"{who} refused the step at t = {t:.6g} s: {name} ({why})")


# what wmrsab_step returns (wmrsab_status): on any but ok the state is unchanged and the output zero
STATUSES = (
    ("WMRSAB_OK", "the step ran; apply out.U1, out.U2 until the next period"),
    ("WMRSAB_EVAL_FAILED", "the generated core reported an error"),
    ("WMRSAB_BAD_MEASUREMENT", "x, y, theta, v or w is not finite"),
    ("WMRSAB_BAD_PERIOD", "T_c is not finite or not > 0"),
    ("WMRSAB_BAD_TIME", "k is not after the last accepted step's (t_k = k T_c: each period its own k)"),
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
            raise ControllerFolderError(f"--controller {folder}: not an export folder (no {MARKER}); run wmrsab export")
        info = read_marker(folder)
        spec = model_json()["controller"]
        gen = spec["generator"]
        self.state_names, self.measured = tuple(spec["state"]), tuple(spec["measured"])
        self.reference, self.outputs = tuple(spec["reference"]), tuple(spec["outputs"])
        real = ctypes.c_double if info["precision"] == "double" else ctypes.c_float
        build = folder / "build"  # the export's build outputs, apart from its sources
        lib_path = build / "libwmrsab_controller.so"
        try:
            build.mkdir(exist_ok=True)
            (build / "sil.c").write_text(sil_source(spec))
        except OSError as exc:
            raise WmrsabError(f"--controller {folder}: cannot write {build} ({exc.strerror or exc})") from None
        cmd = ["gcc", "-std=c99", "-O2", "-shared", "-fPIC", "-I.", "-o", str(lib_path), "wmrsab_controller.c",
               "wmrsab_core.c", "build/sil.c", "-lm"]  # fmt: skip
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
        self.state_reals = state_reals(spec)
        counters = {"unsigned long": ctypes.c_ulong, "int": ctypes.c_int}
        self._State = type(
            "State", (ctypes.Structure,),
            {"_fields_": [(f, real) for f in self.state_reals] + [(n, counters[c]) for n, c in COUNTERS]},
        )  # fmt: skip
        lib.wmrsab_sil_state_size.restype = ctypes.c_size_t
        if lib.wmrsab_sil_state_size() != ctypes.sizeof(self._State):
            raise ControllerFolderError(
                f"--controller {folder}: its wmrsab_state is not this version's; export the folder again"
            )
        names = info["params"]
        if not set(names) <= set(p_names()):
            raise ControllerFolderError(
                f"--controller {folder / MARKER}: reads parameters this version has not; export the folder again"
            )
        self.param_names = tuple(names)
        Params = struct("Params", self.param_names)  # the field order of wmrsab_params: what the controller reads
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
        exported = np.array([getattr(self.params, f) for f in self.param_names])
        ours = dict(zip(p_names(), np.asarray(p, float)))
        if len(p) != len(p_names()) or not np.array_equal(
            exported, np.asarray([ours[n] for n in self.param_names], real)
        ):
            raise ControllerFolderError(
                f"--controller {folder}: the export carries other parameters than this scenario; export this scenario"
            )
        if not _same_reference(self.ref, gen["start"], ref, real):
            raise ControllerFolderError(
                f"--controller {folder}: the export carries another trajectory than this scenario; export this scenario"
            )
        self._init, self._step = lib.wmrsab_init, lib.wmrsab_step
        self._step.restype = ctypes.c_int
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p,
                               real, ctypes.c_void_p]  # fmt: skip
        D = ctypes.POINTER(ctypes.c_double)
        lib.wmrsab_sil_begin.argtypes = [ctypes.c_void_p, D]
        lib.wmrsab_sil_full.argtypes = [ctypes.c_void_p, D]
        lib.wmrsab_sil_step.argtypes = [ctypes.c_void_p, D, ctypes.c_double, D, ctypes.c_double, D]
        lib.wmrsab_sil_step.restype = ctypes.c_int
        self._real, self.precision = real, info["precision"]
        self._state, self._m, self._out = self._State(), self._Meas(), self._Out()
        self._full = np.zeros(len(self.state_names) + 1)
        self._y = np.zeros(len(self.outputs) + len(self.reference))

    def address(self, symbol: str) -> int:
        """The address of one of the export's functions (for the compiled driver)."""
        import ctypes

        return int(ctypes.cast(getattr(self._lib, symbol), ctypes.c_void_p).value or 0)

    def context(self) -> int:
        """The address of the export's own wmrsab_state (the compiled driver steps it in place)."""
        import ctypes

        return ctypes.addressof(self._state)

    def initial_state(self, x0: dict[str, float]) -> np.ndarray:
        """wmrsab_init from the pose x0; the controller's state as the simulation carries it."""
        q0 = np.array([x0["x"], x0["y"], x0["theta"]], float)
        self._lib.wmrsab_sil_begin(self.context(), _dp(q0))
        return self.full_state()[: len(self.state_names)].copy()

    def full_state(self, reals: np.ndarray | None = None) -> np.ndarray:
        """The export's state as the simulation carries it (the controller's, then the generator's
        heading; the arc and the turns added back), after setting its real fields to reals (in the
        order of state_reals: a board's state) when given."""
        if reals is not None:
            for name, v in zip(self.state_reals, reals):
                setattr(self._state, name, v)
        self._lib.wmrsab_sil_full(self.context(), _dp(self._full))
        return self._full.copy()

    def update(self, t: float, xc: np.ndarray, m: np.ndarray, T_c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_k, xc_{k+1}, q_ref(t_k)), as DiscreteController.update, at step k = t / T_c. The export
        carries its own state, as firmware does (xc, the caller's copy, is not read back): the values
        returned have its arc and turns added back, as the simulation carries them."""
        m = np.ascontiguousarray(m, float)
        status = self._lib.wmrsab_sil_step(self.context(), _dp(self._full), t, _dp(m), T_c, _dp(self._y))
        if status:
            raise refusal("the exported controller", status, t)
        ny = len(self.outputs)
        return self._y[:ny].copy(), self._full[: len(self.state_names)].copy(), self._y[ny:].copy()


def _dp(a: np.ndarray) -> Any:
    import ctypes

    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def sil_source(spec: dict) -> str:
    """What ExportedController adds to an export to call it from the loops: its parameters and
    trajectory, and a step on double arrays (any precision) on the caller's wmrsab_state."""
    state, measured, outputs = spec["state"], spec["measured"], spec["outputs"]
    arc = "".join(f"  full[{state.index(n)}] += arc;\n" for n in ("h_d1", "h1_odo"))
    lo = "".join(f"  full[{i}] += (double)st->{c};\n" for i, c in enumerate(compensations(state)))
    heading = f"  full[{state.index('h_d2')}] += turn;\n  full[{len(state)}] += turn;\n"
    theta_ref = len(outputs) + spec["reference"].index("theta_ref")
    meas = "".join(f"  meas.{n} = (wmrsab_real)m[{i}];\n" for i, n in enumerate(measured))
    return f"""#include <math.h>
#include <stddef.h>
#include "params.h"
#include "reference.h"
size_t wmrsab_sil_state_size(void);
void wmrsab_sil_begin(wmrsab_state* st, const double q0[3]);
void wmrsab_sil_full(const wmrsab_state* st, double* full);
int wmrsab_sil_step(wmrsab_state* st, double* full, double t, const double* m, double T_c, double* out);
void wmrsab_sil_params(wmrsab_params* p);
void wmrsab_sil_reference(wmrsab_reference* r);
void wmrsab_sil_params(wmrsab_params* p) {{ *p = WMRSAB_PARAMS; }}
void wmrsab_sil_reference(wmrsab_reference* r) {{ *r = WMRSAB_REFERENCE; }}
size_t wmrsab_sil_state_size(void) {{ return sizeof(wmrsab_state); }}
void wmrsab_sil_begin(wmrsab_state* st, const double q0[3]) {{
  wmrsab_real q[3];
  q[0] = (wmrsab_real)q0[0]; q[1] = (wmrsab_real)q0[1]; q[2] = (wmrsab_real)q0[2];
  wmrsab_init(st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, q);
}}
/* the controller's state then the generator's heading, as the simulation carries them: the arc and
 * the whole turns the step took out added back (in double) */
void wmrsab_sil_full(const wmrsab_state* st, double* full) {{
  const wmrsab_real* fields = (const wmrsab_real*)(const void*)st;
  double arc = (double)st->arc_base + (double)st->arc_base_lo, turn = 6.283185307179586 * (double)st->turns;
  int i;
  for (i = 0; i < WMRSAB_N_STATE + 1; ++i) full[i] = (double)fields[i];
{lo}{arc}{heading}}}
/* one period at t = k T_c on the caller's state; full: the state after it (wmrsab_sil_full); out:
 * the outputs, then q_ref (its heading whole, as the generator carries it on) */
int wmrsab_sil_step(wmrsab_state* st, double* full, double t, const double* m, double T_c, double* out) {{
  wmrsab_measurement meas;
  wmrsab_output o;
  const wmrsab_real* got = (const wmrsab_real*)(const void*)&o;
  int i, status;
{meas}  status = wmrsab_step(st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, (unsigned long)llround(t / T_c), &meas,
                       (wmrsab_real)T_c, &o);
  if (status) return status;
  wmrsab_sil_full(st, full);
  for (i = 0; i < WMRSAB_N_OUTPUTS + WMRSAB_N_REFERENCE; ++i) out[i] = (double)got[i];
  out[{theta_ref}] = full[WMRSAB_N_STATE]; /* q_ref's heading is the generator's carried one, whole */
  return 0;
}}
"""


MARKER_SHAPE = Shape(
    {"type": "object", "properties": {
        "precision": {"enum": list(PRECISIONS)}, "period": {"type": "number", "exclusiveMinimum": 0},
        "complete": {"const": True}, "params": {"type": "array", "items": {"type": "string"}, "minItems": 1}},
     "required": ["precision", "period", "complete", "params"]},
    "export the folder again (wmrsab export)",
)  # fmt: skip


def read_marker(folder: Path) -> dict[str, Any]:
    """The export's wmrsab-export.json, checked against the build it describes: one line otherwise.
    An export that failed or was stopped says complete: false."""
    where = folder / MARKER
    info = read_json(where, MARKER_SHAPE)
    precision = info["precision"]
    try:
        header = (folder / "wmrsab_controller.h").read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ControllerFolderError(f"--controller {folder}: no readable wmrsab_controller.h ({exc})") from None
    if f"typedef {PRECISIONS[precision]} wmrsab_real;" not in header:
        raise ControllerFolderError(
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
