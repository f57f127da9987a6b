"""An export folder's controller, called from the loops (software in the loop). Below the loops
and the export command in the import order: it reads an export, it writes none."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError

MARKER = "wmrsab-export.json"  # names a folder as an export (one that exists and is not is refused)


class ExportedController:
    """An export folder's controller, built as a shared library and called per period (software in
    the loop): the same interface as the built-in DiscreteController, running the exported C
    (wmrsab_init, wmrsab_step) with the export's own parameters (params.h)."""

    def __init__(self, folder: Path, p: np.ndarray) -> None:
        import ctypes
        import subprocess

        from wmrsab._runtime.generated import model_json

        folder = Path(folder)
        if not (folder / MARKER).is_file():
            raise WmrsabError(f"--controller {folder}: not an export folder (no {MARKER}); run wmrsab export")
        info = json.loads((folder / MARKER).read_text())
        spec = model_json()["controller"]
        self.state_names, self.measured = tuple(spec["state"]), tuple(spec["measured"])
        self.reference, self.outputs = tuple(spec["reference"]), tuple(spec["outputs"])
        real = ctypes.c_double if info["precision"] == "double" else ctypes.c_float
        lib_path = folder / "libwmrsab_controller.so"
        (folder / "sil.c").write_text(
            '#include "params.h"\nvoid wmrsab_sil_params(wmrsab_params* p);\n'
            "void wmrsab_sil_params(wmrsab_params* p) { *p = WMRSAB_PARAMS; }\n"
        )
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

        self._State = struct("State", self.state_names)
        Params = struct("Params", p_names())  # the field order of wmrsab_params: model.json's parameters
        self._Meas = type(
            "Measurement", (ctypes.Structure,),
            {"_fields_": [(f, real) for f in (*self.measured, *self.reference)] + [("d", real * 6)]},
        )  # fmt: skip
        self._Out = struct("Output", self.outputs)
        self.params = Params()
        lib.wmrsab_sil_params(ctypes.byref(self.params))
        exported = np.array([getattr(self.params, f) for f in p_names()])
        if len(exported) != len(p) or not np.array_equal(exported, np.asarray(p, real)):
            raise ScenarioError(
                f"--controller {folder}: the export carries other parameters than this scenario; export this scenario"
            )
        self._init, self._step = lib.wmrsab_init, lib.wmrsab_step
        self._step.restype = ctypes.c_int
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, real, ctypes.c_void_p, real, ctypes.c_void_p]
        self._real, self.precision = real, info["precision"]
        self._state, self._m, self._out = self._State(), self._Meas(), self._Out()

    def address(self, symbol: str) -> int:
        """The address of one of the export's functions (for the compiled driver)."""
        import ctypes

        return int(ctypes.cast(getattr(self._lib, symbol), ctypes.c_void_p).value or 0)

    def initial_state(self, x0: dict[str, float]) -> np.ndarray:
        import ctypes

        q0 = (self._real * 3)(x0["x"], x0["y"], x0["theta"])
        self._init(ctypes.byref(self._state), ctypes.byref(self.params), q0)
        return np.array([getattr(self._state, n) for n in self.state_names], float)

    def step(self, t, xc, m, q_ref, d, T_c) -> tuple[np.ndarray, np.ndarray]:
        import ctypes

        for n, v in zip(self.state_names, xc):
            setattr(self._state, n, v)
        for n, v in zip((*self.measured, *self.reference), (*m, *q_ref)):
            setattr(self._m, n, v)
        self._m.d[:] = list(d)
        if self._step(ctypes.byref(self._state), ctypes.byref(self.params), t, ctypes.byref(self._m), T_c,
                      ctypes.byref(self._out)):  # fmt: skip
            raise WmrsabError("the exported controller step failed to evaluate")
        y = np.array([getattr(self._out, n) for n in self.outputs], float)
        return y, np.array([getattr(self._state, n) for n in self.state_names], float)


def p_names() -> tuple[str, ...]:
    from wmrsab._runtime.generated import load_model

    return tuple(load_model().params)
