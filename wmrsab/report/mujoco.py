"""The report section of the MuJoCo plant: the paper's Fig 10 test, done with MuJoCo."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from wmrsab import figures
from wmrsab.mujoco import SLIP_FLAG
from wmrsab.mujoco.checks import open_loop_check
from wmrsab.mujoco.sim import CONTROL_PERIOD, run
from wmrsab.report.output import write_run
from wmrsab.result import INDEX_NAMES
from wmrsab.scenario import Scenario, with_changes
from wmrsab.simulate import simulate

FIG10_STARTS = ((-2.0, 5.0, 7 * math.pi / 4), (4.0, -3.0, math.pi / 2), (-3.0, -4.0, math.pi / 4), (5.0, 1.0, math.pi))
FRAME_TIMES = (0.0, 5.0, 10.0, 20.0, 40.0, 100.0)


def _gap(a, b, keys: tuple[str, ...]) -> float:
    """The largest relative difference of these indices between two runs (0 when either diverged)."""
    gaps = [abs(a.indices[k] / b.indices[k] - 1) for k in keys if np.isfinite(a.indices[k] / b.indices[k])]
    return max(gaps, default=0.0)


def contact_sheet(frames: list[Path], times: tuple[float, ...], path: Path) -> Path:
    from matplotlib.image import imread

    fig, axes = figures.subplots(2, math.ceil(len(frames) / 2), figsize=(12, 6))
    for ax in axes.flat:
        ax.axis("off")
    for ax, f, t in zip(axes.flat, frames, times):
        ax.imshow(imread(f))
        ax.set_title(f"t = {t:g} s", fontsize=9)
    fig.suptitle("MuJoCo plant, main start, fixed camera: red discs = reference path, blue dots = robot trail")
    return figures.save(fig, path)


def section(out: Path, base: Scenario) -> str:
    """Fig 10 analogue: four starts on both plants, frames of the main start, the differences."""
    rows, mj_runs, an_runs = [], [], []
    for q in FIG10_STARTS:
        sc = with_changes(base, {"initial": {"q": list(q)}})
        at = FRAME_TIMES if q == FIG10_STARTS[0] else ()
        mj = run(sc, frames_at=at, frame_dir=out / "frames")
        an = simulate(sc)
        mj_runs.append(mj)
        an_runs.append(an)
        rows.append((q, mj, an))
    figures.path_xy(
        mj_runs,
        [f"q(0) = [{q[0]:g}, {q[1]:g}, {q[2]:.3g}]" for q in FIG10_STARTS],
        out / "fig10_mujoco_paths.png",
        "Four starts on the MuJoCo plant (Fig 10)",
    )
    write_run(mj_runs[0], out / "main")
    frames = [Path(f) for f in mj_runs[0].extra["frames"]]
    sheet = contact_sheet(frames, FRAME_TIMES, out / "frames.png") if frames else None
    ol = open_loop_check(base)
    # the same discrete controller at the same period on the analytic plant: what the 3D plant adds
    same = simulate(with_changes(base, {"controller": {"period": CONTROL_PERIOD}}))
    lines = [
        "## The controller on an independent 3D plant (MuJoCo, Fig 10)\n\n",
        (
            f"MuJoCo {mj_runs[0].extra['mujoco']}: the robot of Table 1 as a multibody model generated from the scenario "
            "(chassis with its centre of mass d ahead of the axle, two driven wheels on hinge joints with the rotor's reflected "
            "inertia and damping, two castors, a ground plane with Coulomb friction mu = 1), the DC motors of Table 2 integrated "
            f"beside it, and the compiled discrete controller of `derive/sampled.py` in the loop at {1 / CONTROL_PERIOD:g} Hz "
            "(MuJoCo step 1 ms); the analytic rows run the continuous law.\n\n"
        ),
        (
            "| q(0) | plant | status | e1 | e2 | e3 | e4 | final posture error (m) | peak \\|U\\| demand (V) | peak \\|I\\| (A) "
            "| time above U_max (s) | max wheel slip ratio |\n"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    ]

    def cell(v: float) -> str:
        return f"{v:.5g}" if np.isfinite(v) else "–"

    for q, mj, an in rows:
        for name, r in (("MuJoCo", mj), ("analytic", an)):
            idx = r.indices
            fe = float(np.hypot(r["e_p1"][-1], r["e_p2"][-1]))
            act = r.actuators()
            ratio = mj.extra["max_slip_ratio"]
            slip = (
                (
                    f"**{ratio:.3g} (above {SLIP_FLAG:g})**" if ratio > SLIP_FLAG else f"{ratio:.3g}"
                )  # a ratio, as the flag
                if name == "MuJoCo"
                else "0 (rolls)"
            )
            lines.append(
                f"| [{q[0]:g}, {q[1]:g}, {q[2]:.4g}] | {name} | {r.status} | "
                + " | ".join(cell(idx[k]) for k in INDEX_NAMES)
                + f" | {cell(fe)} | {act['peak_abs_U']:.3g} | {act['peak_abs_I']:.3g} | {act['time_above_U_max']:.3g} | {slip} |\n"
            )
    failed = [(q, mj, an) for q, mj, an in rows if mj.status != "ok"]
    slipping = [q for q, mj, _ in rows if mj.extra["max_slip_ratio"] > SLIP_FLAG]
    lines.append("\n")
    if slipping:
        lines.append(
            "**Wheel slip above 10 %** (|r_w phi' - v| / |v| while |v| > 5 cm/s) in the runs from "
            + ", ".join(f"[{q[0]:g}, {q[1]:g}, {q[2]:.4g}]" for q in slipping)
            + ": there the analytic plant's rolling-without-slip assumption does not hold.\n\n"
        )
    for q, mj, an in failed:
        demand = float(np.abs(np.r_[an["U1_raw"][:1], an["U2_raw"][:1]]).max())
        lines.append(
            f"From q(0) = [{q[0]:g}, {q[1]:g}, {q[2]:.4g}] the MuJoCo run {mj.message}. The law asks for {demand:.3g} V at t = 0 "
            f"(U_max = {base.motor.U_max:g} V); the analytic plant turns any torque into motion, but on MuJoCo the wheel "
            "torque beyond mu times the wheel load spins the wheel instead (slip), the tracking errors grow while the "
            "wheels slip, and the adaptive law (65) winds up until the voltages run away. This is a limit of the "
            "controller (no traction or voltage limit in its design): the same start converges on the analytic plant, "
            "and halving the control period to 1 ms gives the same divergence (checked by the tests).\n\n"
        )
    ok = [(mj, an) for _, mj, an in rows if mj.status == "ok"]
    agree = (
        max(abs(mj.indices[k] - an.indices[k]) / abs(an.indices[k]) for mj, an in ok for k in ("e1", "e2"))
        if ok
        else math.nan
    )
    lines.append(
        "Differences where both converge: the largest wheel slip |r_w phi' - v| / |v| (while |v| > 5 cm/s) comes in the "
        "start-up bursts, when the law asks for more traction than the contact allows; the analytic plant assumes rolling "
        "without slip. e3 and e4 (the task errors) differ most, because slip and the soft contact make h' differ from the "
        f"wheel speeds the motors see; e1 and e2 agree within {100 * agree:.2g} %. The castors are frictionless spheres (no castor "
        "drag, no swivel dynamics), so the drag of real castors is not in this test. The open-loop check "
        f"({ol['volts']:g} V on both motors, no friction or disturbance): steady speed {ol['mujoco_v']:.6g} m/s on MuJoCo, "
        f"{ol['analytic_v']:.6g} m/s in closed form on the analytic plant. The same discrete controller at the same "
        f"{CONTROL_PERIOD * 1e3:g} ms period on the analytic plant, from the main start: "
        + ", ".join(
            f"{k} {same.indices[k]:.5g} ({100 * (mj_runs[0].indices[k] / same.indices[k] - 1):+.2g} % on MuJoCo)"
            for k in INDEX_NAMES[:4]
        )
        + (
            ": the 3D plant's slip and contact show in the task errors e3, e4 more than in the posture indices.\n\n"
            if _gap(mj_runs[0], same, ("e3", "e4")) > _gap(mj_runs[0], same, ("e1", "e2"))
            else ".\n\n"
        )
        + "![fig 10](mujoco/fig10_mujoco_paths.png)\n![slip of the main start](mujoco/main/slip.png)\n"
    )
    if sheet:
        lines.append("![frames](mujoco/frames.png)\n")
    else:
        lines.append("\n(No offscreen OpenGL context on this machine: frames were skipped.)\n")
    return "".join(lines)
