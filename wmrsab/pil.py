"""Processor in the loop (issue 32, item 6): the exported step on an emulated Cortex-M4F.

`wmrsab export` writes a bare-metal program for QEMU's `mps2-an386` board (startup, linker script,
`pil.c`; `make pil` cross-builds `pil.elf` with Debian's gcc-arm-none-eabi). It reads a period's
number k, T_c and the measurement from a named pipe (ARM semihosting: a whole frame per trap; the
board's UART moved a byte per QEMU main-loop turn, 3 ms a step), runs `wmrsab_step` between two
reads of SysTick, and writes back the status, the SysTick count, the outputs and the state.
`PilController` starts the board (`qemu-system-arm -icount shift=0`) and serves the compiled
driver as the software-in-the-loop build does: the plant stays on the host, the step runs on the
board.

With `-icount shift=0` QEMU advances its virtual clock by 1 ns per instruction, and SysTick counts
the board's 25 MHz clock, so one tick is 40 instructions: the cost per step is deterministic (the
same run gives the same counts) but is not a cycle count (QEMU is not cycle-accurate: no pipeline,
flash wait states or FPU latencies).
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError

INSTRUCTIONS_PER_TICK = 40  # -icount shift=0: 1 ns per instruction; SysTick at the board's 25 MHz
QEMU = ("qemu-system-arm", "-machine", "mps2-an386", "-cpu", "cortex-m4", "-display", "none", "-monitor", "none",
        "-serial", "none", "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel")  # fmt: skip

STARTUP = r"""/* startup.c: reset and vectors for QEMU's mps2-an386 (Cortex-M4F): the FPU on, .data copied,
 * .bss zeroed, then main. */
#include <stdint.h>
extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void wmrsab_reset(void);
static void wmrsab_halt(void) { for (;;) {} }
void wmrsab_reset(void) {
  uint32_t *src = &_sidata, *dst = &_sdata;
  *(volatile uint32_t*)0xE000ED88u |= (0xFu << 20); /* CPACR: CP10 and CP11 full access (the FPU) */
  __asm volatile("dsb\n isb");
  while (dst < &_edata) *dst++ = *src++;
  for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
  main();
  wmrsab_halt();
}
typedef union { uint32_t* sp; void (*handler)(void); } wmrsab_vector; /* ISO C: no pointer casts */
__attribute__((section(".vectors"), used)) static const wmrsab_vector wmrsab_vectors[16] = {
  {.sp = &_estack}, {.handler = wmrsab_reset}, {.handler = wmrsab_halt}, {.handler = wmrsab_halt},
  {.handler = wmrsab_halt}, {.handler = wmrsab_halt}, {.handler = wmrsab_halt}, {0}, {0}, {0}, {0},
  {.handler = wmrsab_halt}, {.handler = wmrsab_halt}, {0}, {.handler = wmrsab_halt}, {.handler = wmrsab_halt},
};
"""

LINKER = """/* mps2.ld: mps2-an386's code memory at 0 and its SRAM at 0x20000000 */
MEMORY { FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4M }
_estack = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS {
  .text : { KEEP(*(.vectors)) *(.text*) *(.rodata*) . = ALIGN(4); } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  _sidata = LOADADDR(.data);
  .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
  .bss (NOLOAD) : { _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > RAM
}
"""

MAIN = r"""/* pil.c: the exported step on the board, driven through two named pipes that the host made in
 * QEMU's working folder (semihosting, -semihosting-config target=native: one trap moves a whole
 * frame; raw bytes, little endian). to_board: q0 (3 reals), then per period k (uint32), T_c and the
 * measurement (reals). from_board: after init and after each step the status (int32), the step's
 * SysTick ticks (uint32: 40 instructions each under QEMU -icount shift=0), the outputs and q_ref,
 * and the state's real fields (WMRSAB_PIL_STATE_REALS). */
#include <stdint.h>
#include "params.h"
#include "reference.h"
#include "wmrsab_controller.h"
#define WMRSAB_PIL_STATE_REALS @STATE_REALS@
#define SYST_CSR (*(volatile uint32_t*)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t*)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t*)0xE000E018u)

static int32_t semihost(int32_t op, void* args) { /* ARM semihosting: bkpt 0xAB, r0 the call, r1 its block */
  register int32_t r0 __asm("r0") = op;
  register void* r1 __asm("r1") = args;
  __asm volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}
static int32_t open_pipe(const char* name, int32_t len, int32_t mode) { /* mode 1: rb, 5: wb */
  uint32_t a[3];
  a[0] = (uint32_t)(uintptr_t)name; a[1] = (uint32_t)mode; a[2] = (uint32_t)len;
  return semihost(0x01, a);
}
static void move(int32_t op, int32_t h, void* p, uint32_t n) { /* 0x06 read, 0x05 write: all n bytes */
  uint8_t* b = (uint8_t*)p;
  while (n) {
    uint32_t a[3];
    int32_t left;
    a[0] = (uint32_t)h; a[1] = (uint32_t)(uintptr_t)b; a[2] = n;
    left = semihost(op, a); /* the bytes not moved */
    if (left < 0 || (uint32_t)left == n) semihost(0x18, (void*)0x20026); /* the host is gone: exit */
    b += n - (uint32_t)left;
    n = (uint32_t)left;
  }
}

int main(void) {
  static wmrsab_state st;
  static wmrsab_output out;
  static uint8_t frame[8 + sizeof(wmrsab_output) + WMRSAB_PIL_STATE_REALS * sizeof(wmrsab_real)];
  wmrsab_real q0[3], in[1 + WMRSAB_N_MEASURED];
  wmrsab_measurement m;
  uint32_t k, a, b, ticks = 0;
  int32_t status = 0;
  int32_t rx = open_pipe("to_board", 8, 1), tx = open_pipe("from_board", 10, 5);
  SYST_RVR = 0xFFFFFFu;
  SYST_CVR = 0;
  SYST_CSR = 5; /* the processor clock, no interrupt */
  move(0x06, rx, q0, sizeof q0);
  wmrsab_init(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, q0);
  for (;;) {
    unsigned i;
    const uint8_t* parts[3];
    parts[0] = (const uint8_t*)&out; parts[1] = (const uint8_t*)&st;
    for (i = 0; i < 4; ++i) frame[i] = (uint8_t)((uint32_t)status >> (8 * i)), frame[4 + i] = (uint8_t)(ticks >> (8 * i));
    for (i = 0; i < sizeof out; ++i) frame[8 + i] = parts[0][i];
    for (i = 0; i < WMRSAB_PIL_STATE_REALS * sizeof(wmrsab_real); ++i) frame[8 + sizeof out + i] = parts[1][i];
    move(0x05, tx, frame, sizeof frame);
    move(0x06, rx, &k, 4);
    move(0x06, rx, in, sizeof in);
@FIELDS@
    a = SYST_CVR;
    status = wmrsab_step(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, k, &m, in[0], &out);
    b = SYST_CVR;
    ticks = (a - b) & 0xFFFFFFu; /* SysTick counts down */
  }
}
"""

MAKE_TARGET = """
# processor in the loop: the step on QEMU's mps2-an386 (Cortex-M4F); wmrsab simulate --controller . --pil
pil: $(B)/pil.elf
$(B)/pil.elf: pil/pil.c pil/startup.c pil/mps2.ld $(SRC) wmrsab_controller.h wmrsab_core.h params.h reference.h
\tmkdir -p $(B)
\t$(ARM_CC) $(ARM_FLAGS) -ffreestanding -nostartfiles -I. -T pil/mps2.ld -Wl,--gc-sections -o $@ pil/startup.c \\
\t\tpil/pil.c $(SRC) -lm
.PHONY: pil
"""


def write_firmware(out: Path, spec: dict, state_reals: int) -> None:
    """The PIL program's sources in out/pil/ (the Makefile's pil target builds them)."""
    (out / "pil").mkdir(exist_ok=True)
    (out / "pil" / "startup.c").write_text(STARTUP)
    (out / "pil" / "mps2.ld").write_text(LINKER)
    fields = "\n".join(f"    m.{n} = in[{1 + i}];" for i, n in enumerate(spec["measured"]))
    (out / "pil" / "pil.c").write_text(MAIN.replace("@FIELDS@", fields).replace("@STATE_REALS@", str(state_reals)))


def pil_in_the_loop(sc: Any, out: Path) -> dict[str, Any]:
    """The scenario's sampled loop with the export's step on the board: its instruction counts and a
    README line, or why not."""
    import wmrsab

    why = missing_tools()
    if why:
        return {"line": f"- on an emulated Cortex-M4F: not run ({why.removeprefix('--pil: ')})"}
    try:
        r = wmrsab.simulate(sc, controller=out, pil=True)
    except WmrsabError as exc:
        return {"line": f"- on an emulated Cortex-M4F: failed ({exc})"}
    n = r.extra.get("pil_instructions") or {}
    if r.status != "ok" or not n:
        return {"line": f"- on an emulated Cortex-M4F: the run {r.status} ({r.message})"}
    line = (
        f"- on an emulated Cortex-M4F (QEMU mps2-an386 -icount shift=0, `wmrsab simulate --controller DIR --pil`): "
        f"{n['median']:,.0f} instructions per step (median), {n['max']:,.0f} at most, over {n['steps']:,} steps "
        f"of {sc.simulation.T:g} s (to {n['resolution']} instructions: deterministic, not a cycle count)"
    )
    return {"line": line, "instructions": n}


def missing_tools() -> str | None:
    """Why PIL cannot run here (one line), or None."""
    for tool, package in (("arm-none-eabi-gcc", "gcc-arm-none-eabi"), ("qemu-system-arm", "qemu-system-arm"),
                          ("make", "make")):  # fmt: skip
        if not shutil.which(tool):
            return f"--pil: no {tool} on this machine (Debian: apt-get install {package})"
    return None


class PilController:
    """An export's step on the emulated board, with the interface of ExportedController (update,
    initial_state) and a C callback for the compiled driver. Close it after the run."""

    def __init__(self, folder: Path, p: np.ndarray, ref: Any) -> None:
        from wmrsab.exported import ExportedController

        why = missing_tools()
        if why:
            raise WmrsabError(why)
        self.host = ExportedController(folder, p, ref)  # the host build: checks, and the state's layout
        folder = Path(folder).resolve()
        if not (folder / "pil" / "pil.c").is_file():
            raise ScenarioError(f"--pil: {folder} has no pil/pil.c (an older export); export the folder again")
        built = subprocess.run(["make", "-C", str(folder), "pil"], capture_output=True, text=True, timeout=600)
        if built.returncode:
            first = (built.stderr.strip().splitlines() or ["no output"])[-1]
            raise WmrsabError(f"--pil: the board's program does not build: {first}")
        self.real = np.float32 if self.host.precision == "single" else np.float64
        self._n_out = len(self.host.outputs) + len(self.host.reference)
        self._n_state = len(self.host.state_reals)  # the state's real fields, which the board sends
        self._reply = 8 + np.dtype(self.real).itemsize * (self._n_out + self._n_state)
        import os
        import tempfile

        self._pipes = Path(tempfile.mkdtemp(prefix="wmrsab-pil-"))  # QEMU's working folder: the board opens these
        for name in ("to_board", "from_board"):
            os.mkfifo(self._pipes / name)
        self._board = subprocess.Popen([*QEMU, str(folder / "build" / "pil.elf")], cwd=self._pipes, stdin=subprocess.DEVNULL,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        self._tx = open(self._pipes / "to_board", "wb", buffering=0)  # noqa: SIM115 - open for the run, closed in close()
        self._rx = open(self._pipes / "from_board", "rb", buffering=0)  # noqa: SIM115
        self.ticks: list[int] = []
        self.error: BaseException | None = None
        self._callback = _STEP_T(self._c_step)

    def close(self) -> None:
        for f in (self._tx, self._rx):
            f.close()
        if self._board.poll() is None:
            self._board.kill()
            self._board.wait()
        shutil.rmtree(self._pipes, ignore_errors=True)

    def _exchange(self, payload: bytes) -> tuple[int, np.ndarray, np.ndarray]:
        self._tx.write(payload)
        data = b""
        while len(data) < self._reply:
            chunk = self._rx.read(self._reply - len(data))
            if not chunk:
                raise WmrsabError("--pil: the emulated board stopped answering (QEMU exited)")
            data += chunk
        status, ticks = np.frombuffer(data[:4], "<i4")[0], np.frombuffer(data[4:8], "<u4")[0]
        values = np.frombuffer(data[8:], self.real).astype(float)
        self.ticks.append(int(ticks))
        return int(status), values[: self._n_out], values[self._n_out :]

    def initial_state(self, x0: dict[str, float]) -> np.ndarray:
        q0 = np.array([x0["x"], x0["y"], x0["theta"]], self.real)
        _, _, reals = self._exchange(q0.tobytes())
        self.ticks.clear()
        self._last = self.host.full_state(reals)
        return self._last[: len(self.host.state_names)].copy()

    def update(self, t: float, xc: np.ndarray, m: np.ndarray, T_c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_k, xc_{k+1}, q_ref(t_k)) from the board, at step k = t / T_c."""
        from wmrsab.exported import refusal

        k = round(t / T_c)
        payload = np.array([k], "<u4").tobytes() + np.array([T_c, *m], self.real).tobytes()
        status, out, reals = self._exchange(payload)
        if status:
            raise refusal("the board", status, t)
        full = self._last = self.host.full_state(reals)
        ny = len(self.host.outputs)
        q_ref = out[ny:].copy()
        q_ref[self.host.reference.index("theta_ref")] = full[len(self.host.state_names)]  # the heading, whole
        return out[:ny].copy(), full[: len(self.host.state_names)].copy(), q_ref

    def _c_step(self, ctx, state, t, m, T_c, out) -> int:  # the driver's exported_step_t; ctx unused
        try:
            y, _, q_ref = self.update(t, np.zeros(0), np.ctypeslib.as_array(m, shape=(len(self.host.measured),)), T_c)
            for i, v in enumerate((*y, *q_ref)):
                out[i] = v
            for i, v in enumerate(self._last):
                state[i] = v
            return 0
        except BaseException as exc:  # noqa: BLE001 - a callback cannot raise into C: kept, said after the run
            self.error = exc
            return 1

    def address(self) -> int:
        return int(ctypes.cast(self._callback, ctypes.c_void_p).value or 0)

    def instructions(self) -> dict[str, float]:
        """The step's cost over the run, in instructions (SysTick ticks x 40 under -icount)."""
        ticks = np.array(self.ticks, float) * INSTRUCTIONS_PER_TICK
        if not len(ticks):
            return {}
        return {"median": float(np.median(ticks)), "max": float(ticks.max()), "steps": len(ticks),
                "resolution": INSTRUCTIONS_PER_TICK}  # fmt: skip


_STEP_T = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_double,
                           ctypes.POINTER(ctypes.c_double), ctypes.c_double, ctypes.POINTER(ctypes.c_double))  # fmt: skip
