"""The README's model-work promise, in temporary copies of the tree: one declaration adds a
parameter that flows to TOML, the compiled loop and sweeps; the gate refuses broken edits."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGE = (ROOT / "docs" / "model-work.md").read_text()  # moved out of the README (issue 23)
MODEL_WORK = PAGE[PAGE.index("## Model work") :]
MODEL_WORK = MODEL_WORK[: MODEL_WORK.index("\n## ", 5)]


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", MODEL_WORK, flags=re.DOTALL)


def _copy(tmp: Path) -> Path:
    root = tmp / "tree"
    for name in ("derive", "generated", "wmrsab"):
        shutil.copytree(ROOT / name, root / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


def _env(root: Path, tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env.update(PYTHONPATH=str(root), PYTHONHASHSEED="0", WMRSAB_CACHE=str(tmp / "cache"))
    return env


def _run(args: list[str], root: Path, tmp: Path) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=root, env=_env(root, tmp), capture_output=True, text=True, timeout=600)


def _edit(path: Path, anchor: str, new: str, after: bool = True) -> None:
    src = path.read_text()
    assert src.count(anchor) == 1, f"{path.name}: anchor not unique: {anchor!r}"
    path.write_text(src.replace(anchor, anchor + new if after else new))


def _derive(root: Path, tmp: Path) -> subprocess.CompletedProcess:
    return _run([sys.executable, "-m", "derive"], root, tmp)


CALM = """[disturbance]
a1 = [0.0, 0.0, 0.0]
b1 = [0.0, 0.0, 0.0]
a2 = 0.0
b2 = 0.0
[initial]
q = [2.0, 0.0, 1.5707963267948966]
[simulation]
T = 40.0
"""


@pytest.mark.slow(reason="the README's worked example: a derivation, a compile and a run")
def test_readme_worked_example_adds_rolling_resistance_end_to_end(tmp_path):
    root = _copy(tmp_path)
    param_line, term_line = (b.rstrip("\n") + "\n" for b in _blocks("python")[:2])
    (toml_block,) = _blocks("toml")
    src = (root / "derive" / "parameters.py").read_text()
    anchor = '"Coulomb friction coefficient of (70), on q\' in the world frame", "nonnegative"),\n'
    assert src.count(anchor) == 1
    (root / "derive" / "parameters.py").write_text(src.replace(anchor, anchor + param_line))
    _edit(
        root / "derive" / "plant.py",
        '"Coulomb friction f_c sgn(q\') of (70)": rates.applyfunc(lambda r: sym.f_c * smooth_sign(r, sym.eps_f)),\n',
        term_line,
    )
    proc = _derive(root, tmp_path)
    assert proc.returncode == 0, proc.stderr
    verification = (root / "generated" / "VERIFICATION.md").read_text()
    assert re.search(r"\| \(70\) \| rolling resistance c_rr sgn\(v\) dissipates.*\| holds \|", verification)
    assert "`c_rr`" in (root / "generated" / "PARAMETERS.md").read_text()
    model = json.loads((root / "generated" / "model.json").read_text())
    assert "c_rr" in model["params"] and "c_rr" in model["comparison_loops"]["asmdac"]["params"]

    (root / "calm.toml").write_text(CALM)
    assert "c_rr = 20.0" in toml_block
    (root / "crr.toml").write_text(CALM + toml_block)
    cli = [sys.executable, "-m", "wmrsab.cli"]
    for name in ("calm", "crr"):
        proc = _run([*cli, "simulate", "--scenario", f"{name}.toml", "--out", f"out-{name}"], root, tmp_path)
        assert proc.returncode == 0, proc.stderr
    a, b = (pd.read_csv(root / f"out-{n}" / "series.csv") for n in ("calm", "crr"))
    late = a["t"] >= 20.0
    # closed form: each wheel carries half the force, K_m dI = r_g r_w c_rr / 2, dU = R_m dI at steady speed
    sc = model["parameters"]
    default = {e["key"]: e["default"] for e in sc if e["section"] == "motor"}
    r_w = next(e["default"] for e in sc if e["key"] == "r_w")
    extra = default["R_m"] * default["r_g"] * r_w * 20.0 / (2 * default["K_m"])
    for u in ("U1", "U2"):
        measured = float((b[u][late] - a[u][late]).mean())
        assert measured == pytest.approx(extra, rel=0.02), (u, measured, extra)

    proc = _run([*cli, "simulate", "--plant", "mujoco", "--scenario", "crr.toml"], root, tmp_path)
    assert proc.returncode == 2 and "robot.c_rr" in proc.stderr and "MuJoCo" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr

    (root / "crr-sweep.toml").write_text('[base.simulation]\nT = 2.0\n[grid]\n"robot.c_rr" = [0.0, 20.0]\n')
    proc = _run([*cli, "sweep", "crr-sweep.toml", "--out", "sweep", "--workers", "1"], root, tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = pd.read_parquet(root / "sweep" / "results.parquet")
    assert sorted(rows["robot.c_rr"]) == [0.0, 20.0] and set(rows["status"]) <= {"ok"}


MUTATIONS = {
    "k3 sign in the law (63)": ("derive/sab.py", "        + c.k3 * S\n", "        - c.k3 * S\n", "(66)"),
    "h_d'' negated where the loop is assembled": (
        "derive/closed_loop.py",
        "c.hdd_d: hd_ddot[i]}",
        "c.hdd_d: -hd_ddot[i]}",
        "[derived loop] V3' (60) along the emitted closed loop",
    ),
    "back-EMF dropped from the plant": (
        "derive/plant.py",
        " - sym.K_b * inv_rg * Jp * S * hdot",
        "",
        "[derived plant] power balance",
    ),
}


@pytest.mark.slow(reason="a derivation per mutation")
@pytest.mark.parametrize("name", list(MUTATIONS))
def test_the_gate_refuses_a_mutation_naming_the_check(tmp_path, name):
    path, old, new, caught_by = MUTATIONS[name]
    root = _copy(tmp_path)
    _edit(root / path, old, new, after=False)
    proc = _derive(root, tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "differ from the outcomes recorded in derive/expected.py" in proc.stderr
    assert caught_by in proc.stderr and "FAILS (expected to hold)" in proc.stderr
    assert "Traceback" not in proc.stderr
    # the runtime refuses what was written while the gate failed
    probe = _run(
        [sys.executable, "-c", "from wmrsab._runtime.generated import load_model; load_model()"], root, tmp_path
    )
    assert probe.returncode != 0 and "differing from derive/expected.py" in probe.stderr


@pytest.mark.slow(reason="a derivation up to the failing function")
def test_an_undeclared_symbol_is_one_line_naming_it_and_the_function(tmp_path):
    root = _copy(tmp_path)
    _edit(
        root / "derive" / "plant.py",
        '"viscous friction f_v q\' of (70)": sym.f_v * rates,',
        '"viscous friction f_v q\' of (70)": sym.f_v * rates + sp.Symbol("c_xx") * rates,',
        after=False,
    )
    proc = _derive(root, tmp_path)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    # the first function built that reads it: the comparison loop in one process, the plant loop when forked
    assert re.search(r"closed_loop_(derived|asmdac): symbol c_xx is neither", line) and "derive/parameters.py" in line


def test_runtime_refuses_a_checkout_whose_generated_code_differs(tmp_path):
    """The package in use runs its own generated/; a checkout with another one is refused (exit 3)."""
    root = _copy(tmp_path)
    shutil.rmtree(root / "wmrsab")  # the package in use is the one under test, with its own generated/
    manifest = root / "generated" / "manifest.json"
    manifest.write_text(manifest.read_text().replace('"casadi"', '"casadi_"', 1))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = f"import sys; sys.path.insert(0, {str(ROOT)!r}); from wmrsab.cli import main; sys.exit(main(['simulate']))"
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True)
    assert proc.returncode == 3, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert str(root / "generated") in line and str(ROOT / "generated") in line and "pip install -e ." in line
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=root, env={**env, "WMRSAB_ANY_CHECKOUT": "1"}, capture_output=True, text=True
    )
    assert proc.returncode != 3


def test_version_names_the_generated_code_in_use():
    proc = subprocess.run(
        [sys.executable, "-m", "wmrsab.cli", "--version"], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert re.match(r"wmrsab \S+; generated code manifest [0-9a-f]{12} in /", proc.stdout)
