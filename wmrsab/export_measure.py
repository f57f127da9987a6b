"""What an export measures of itself on the exporting machine: the replay and step time (make
check), the Cortex-M4F build's size, stack chain and outside calls (make m4), and the single build
in the MuJoCo loop."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any


def measure(out: Path) -> dict[str, Any]:
    """Build and replay (make check), and the Cortex-M4F build (make m4): what they print, or why not."""
    import shutil
    import subprocess

    lines: list[str] = []
    result: dict[str, Any] = {"lines": lines}
    if not (shutil.which("make") and shutil.which("gcc")):
        lines.append("- not measured: no make or gcc on the exporting machine")
        return result
    check = subprocess.run(["make", "-C", str(out), "check", "TOL=1"], capture_output=True, text=True, timeout=600)
    for line in check.stdout.splitlines():
        if "1 + |value|: " in line:
            result["replay_error"] = float(line.split("1 + |value|: ")[1].split()[0])
        if "step" in line:  # the replay's error (whatever the precision) and the step's time
            lines.append(f"- host{'' if check.returncode == 0 else ' (failed)'}: {line.split(' (tolerance')[0]}")
    if shutil.which("arm-none-eabi-gcc"):
        m4 = subprocess.run(["make", "-C", str(out), "m4"], capture_output=True, text=True, timeout=600)
        printed = m4.stdout.splitlines()
        size = [line for line in printed if line.strip().startswith(("text", *"0123456789"))]
        lines.append("- Cortex-M4F (arm-none-eabi-gcc -O2 -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard), bytes:")
        lines += [f"      {line}" for line in size]
        total, chain, outside = stack_chain(out)
        if total:
            result["stack_bytes"] = total
            lines.append(
                f"- stack, the deepest chain from wmrsab_step (-fcallgraph-info): {total:,} bytes "
                f"({' + '.join(f'{name} {n:,}' for name, n in chain)}), and what the library calls below take"
            )
        called = sorted({ln.split()[-1] for ln in printed if ln.strip().startswith("U ")} - set(CORE_NAMES))
        if called:
            result["calls_outside"] = called
            lines.append(f"- calls outside the export (arm-none-eabi-nm -u): {', '.join(called)}")
        if outside:
            lines.append(f"- library functions below wmrsab_step, their own stack not counted: {', '.join(outside)}")
        result["m4"] = m4.returncode == 0
    else:
        lines.append("- Cortex-M4F: not built (no arm-none-eabi-gcc; Debian: apt-get install gcc-arm-none-eabi)")
    return result


CORE_NAMES = ("wmrsab_controller_increment", "wmrsab_reference_posture", "wmrsab_clock_frequency")


def stack_chain(out: Path, root: str = "wmrsab_step") -> tuple[int, list[tuple[str, int]], list[str]]:
    """The deepest stack from root over the call graphs gcc wrote (-fcallgraph-info=su, *.ci): its
    total bytes, the chain (function, its own frame), and the functions below root whose frames gcc
    does not know (libm, libc: not counted). (0, [], []) without the graphs."""
    node = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
    edge = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
    frame: dict[str, int | None] = {}
    calls: dict[str, set[str]] = {}
    for ci in sorted((out / "build").glob("*.m4.ci")):  # written beside the objects, by make m4
        text = ci.read_text()
        for title, label in node.findall(text):
            m = re.search(r"(\d+) bytes", label)
            if m or title not in frame:
                frame[title] = int(m.group(1)) if m else None
        for a, b in edge.findall(text):
            calls.setdefault(a, set()).add(b)
    if root not in frame:
        return 0, [], []
    best: dict[str, tuple[int, list[tuple[str, int]]]] = {}
    unknown: set[str] = set()

    def deepest(f: str, seen: frozenset) -> tuple[int, list[tuple[str, int]]]:
        if f in best:
            return best[f]
        own = frame.get(f)
        if own is None:
            unknown.add(f.rsplit(":", 1)[-1])
            own = 0
        below = [deepest(g, seen | {f}) for g in calls.get(f, ()) if g not in seen]
        depth, chain = max(below, default=(0, []))
        best[f] = (own + depth, [(f.rsplit(":", 1)[-1], own), *chain])
        return best[f]

    total, chain = deepest(root, frozenset())
    return total, [c for c in chain if c[1]], sorted(unknown)


SINGLE_TOLERANCE = 0.01  # an index that moves by more than this with the float controller is said


def single_in_the_loop(sc: Any, out: Path, period: float) -> dict[str, Any]:
    """The single-precision build in the MuJoCo loop against the built-in double step, over the
    scenario's horizon: how far each index moves; a warning line above 1 %."""
    import warnings

    from wmrsab.scenario import with_changes

    try:
        from wmrsab.mujoco.sim import MujocoUnavailable, run
    except ImportError:  # pragma: no cover - the module imports mujoco lazily
        return {"line": "- single precision in the loop: not measured (no MuJoCo)"}
    run_sc = with_changes(sc, {"controller": {"period": period}})
    try:
        double, single = run(run_sc), run(run_sc, controller=out)
    except MujocoUnavailable:
        return {"line": '- single precision in the loop: not measured (pip install "wmrsab[mujoco]")'}
    if double.status != "ok" or single.status != "ok":
        line = (
            f"- single precision in the loop (MuJoCo): built-in double {double.status}, exported single {single.status}"
        )
        warnings.warn(f"export: {line[2:]}", RuntimeWarning, stacklevel=3)
        return {"line": line, "moved": None}
    moved = {k: abs(single.indices[k] / double.indices[k] - 1) for k in ("e1", "e2", "e3", "e4")}
    line = f"- single precision in the loop (MuJoCo, T = {sc.simulation.T:g} s): the indices move by " + ", ".join(
        f"{k} {100 * v:.2g} %" for k, v in moved.items()
    )
    worst = max(moved, key=lambda k: moved[k])
    if moved[worst] > SINGLE_TOLERANCE:
        warnings.warn(
            f"export: in single precision {worst} moves by {100 * moved[worst]:.3g} % (more than "
            f"{100 * SINGLE_TOLERANCE:g} %) against the double-precision controller on the MuJoCo plant",
            RuntimeWarning,
            stacklevel=3,
        )
    return {"line": line, "moved": moved}
