"""The exported controller (`wmrsab export`), part of `nox -s bench`: one controller period as the
exported C (the folder's own harness, this machine's clock), against the same generated step
called from Python through ctypes (the built-in controller of the MuJoCo loop: the baseline) and
through the CasADi virtual machine (the peer a CasADi user reaches first); then the Cortex-M4F
code size, stack chain and outside calls when Debian's gcc-arm-none-eabi is installed, and the
step's instruction count on an emulated Cortex-M4F (QEMU, processor in the loop) when
qemu-system-arm is too.

    python benchmarks/bench_export.py [--repeat N]
"""

from __future__ import annotations

import argparse
import re
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _per_call(fn, calls: int, repeat: int) -> float:
    """The median over `repeat` rounds of the mean time of one call, in seconds."""
    rounds = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        rounds.append((time.perf_counter() - start) / calls)
    return statistics.median(rounds)


def _python_steps(repeat: int) -> dict[str, float]:
    """One update (generator and step) of the built-in controller, through ctypes and the VM."""
    import casadi as ca

    from wmrsab._runtime.controller import DiscreteController
    from wmrsab._runtime.generated import load_model, model_json
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build
    from wmrsab.scenario import paper_scenario

    sc = paper_scenario(controller={"period": 1e-3})
    model, ref = load_model(), build(sc)
    p = parameter_vector(sc, model)
    ctl = DiscreteController(p, ref)
    xc = ctl.initial_state(dict.fromkeys(ctl.state_names, 0.0) | {"h1": 0.0, "theta": 0.0})
    m = np.array([-2.0, 5.0, 5.5, 0.0, 0.0])
    spec = model_json()["controller"]
    step = ca.Function.load(str(model.root / "casadi" / f"{spec['function']}.casadi"))
    gen = ca.Function.load(str(model.root / "casadi" / f"{spec['generator']['function']}.casadi"))
    zeros_d, zeros_p = np.zeros(len(model_json()["reference_data"])), np.zeros(2)

    def vm() -> None:
        q = gen(0.5, np.array(ref.q0), ref.q0[2], p, zeros_d, zeros_p)
        step(0.5, xc, m, q, p, zeros_d, 1e-3)

    return {
        "ctypes (built-in)": _per_call(lambda: ctl.update(0.5, xc, m, 1e-3), 2000, repeat),
        "CasADi VM": _per_call(vm, 500, repeat),
    }


def _export(out: Path, precision: str) -> dict:
    from wmrsab.export import export
    from wmrsab.scenario import paper_scenario

    return export(paper_scenario(controller={"period": 1e-3}), out, precision)


def _harness_ns(lines: list[str]) -> tuple[float, float, float]:
    """(median, slowest step, worst of any replay) of the harness's step time."""
    for line in lines:
        found = re.search(r"median (\d+) ns, slowest step (\d+) ns .*; worst (\d+) ns", line)
        if found:
            return float(found.group(1)), float(found.group(2)), float(found.group(3))
    raise RuntimeError("the export's harness printed no step time: " + "; ".join(lines))


def export_table(repeat: int) -> list[str]:
    with tempfile.TemporaryDirectory() as tmp:
        infos = {p: _export(Path(tmp) / p, p) for p in ("double", "single")}
    host = {p: _harness_ns(i["measured"]["lines"]) for p, i in infos.items()}
    python = _python_steps(repeat)
    base = host["double"][0]
    lines = [
        "the exported controller (paper scenario, 1 kHz): one period, reference generator and step",
        f"{'call':<34}{'median (ns)':>12}{'slowest (ns)':>13}{'worst (ns)':>12}{'ratio':>8}",
    ]
    for p, (med, slowest, worst) in host.items():
        name = "exported C, " + p + " (harness)"
        lines.append(f"{name:<34}{med:>12.0f}{slowest:>13.0f}{worst:>12.0f}{med / base:>8.2f}")
    for name, t in python.items():
        lines.append(f"{'generated step via ' + name:<34}{t * 1e9:>12.0f}{'':>25}{t * 1e9 / base:>8.1f}")
    lines.append("(slowest: the slowest step's fastest of 20 replays; worst: the slowest of any replay)")
    for p, info in infos.items():
        m4 = [
            line
            for line in info["measured"]["lines"]
            if any(w in line for w in ("Cortex-M4F", "stack", "calls outside", "library functions"))
            or line.startswith("      ")
        ]
        lines.append(f"{p} precision, Cortex-M4F:" if m4 else f"{p} precision: no Cortex-M4F build")
        lines += [f"  {line.strip()}" for line in m4[1:]] if m4 else []
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/bench_export.py")
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args(argv)
    for line in export_table(args.repeat):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
