"""Compile cache, compiler fallback, and the wheel carrying generated/."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHORT = "import wmrsab; r = wmrsab.simulate(wmrsab.paper_scenario(simulation={'T': 1.0})); print(r.engine, r.status)"


@pytest.mark.slow(reason="compiles of the generated C")
def test_concurrent_first_compiles_publish_one_library(tmp_path):
    env = {**os.environ, "WMRSAB_CACHE": str(tmp_path)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", SHORT], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(3)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert all(o.strip() == "compiled ok" for o, _ in outs)
    libs = list(tmp_path.rglob("libwmrsab.so"))
    assert len(libs) == 1 and not list(tmp_path.rglob("*.tmp"))


def test_no_compiler_falls_back_to_the_vm_with_one_warning(tmp_path):
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: broken' >&2\nexit 1\n")
    fake.chmod(0o755)
    env = {**os.environ, "WMRSAB_CACHE": str(tmp_path / "cache"), "CC": str(fake)}
    proc = subprocess.run(
        [sys.executable, "-W", "default", "-c", SHORT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "casadi-vm ok"
    warnings = [ln for ln in proc.stderr.splitlines() if "RuntimeWarning" in ln]
    assert len(warnings) == 1 and "virtual machine" in warnings[0]


def test_wheel_ships_generated_code(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("wmrsab-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("manifest.json", "model.json", "wmrsab_model.c", "wmrsab_model.h", "casadi/step_derived.casadi"):
        assert f"wmrsab/_generated/{f}" in names
    assert "wmrsab/_runtime/driver.c" in names and "wmrsab/_generated/wmrsab_variants.h" in names
    assert "wmrsab/_generated/wmrsab_layout.h" in names
    # every source module ships (a .gitignore pattern once dropped wmrsab/report/__init__.py)
    sources = {f"wmrsab/{p.relative_to(ROOT / 'wmrsab')}" for p in (ROOT / "wmrsab").rglob("*.py")}
    assert sources <= names, sorted(sources - names)


def test_the_driver_sizes_are_model_json_s():
    """driver.c reads its sizes from generated/wmrsab_layout.h (written by derive/ beside model.json),
    the Python side from model.json: both say the same."""
    import re

    from wmrsab._runtime import inputs
    from wmrsab._runtime.generated import generated_dir, model_json

    text = (generated_dir() / "wmrsab_layout.h").read_text()
    macros = {k: int(v) for k, v in re.findall(r"#define (WMRSAB_\w+) (\d+)", text)}
    spec = model_json()["controller"]
    assert macros == {
        "WMRSAB_ND": len(model_json()["reference_data"]),
        "WMRSAB_N_POSITION": len(spec["generator"]["position_data"]),
        "WMRSAB_N_MEASURED": len(spec["measured"]),
        "WMRSAB_N_REFERENCE": len(spec["reference"]),
    }
    assert macros["WMRSAB_ND"] == inputs.ND and macros["WMRSAB_N_POSITION"] == inputs.N_POSITION


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_a_measurement_size_the_driver_does_not_model_stops_its_compilation(tmp_path):
    """A derive/ change that measures a sixth quantity reaches driver.c through wmrsab_layout.h; the
    sensor model writes five, so the driver does not compile, and the line names why."""
    import subprocess

    from wmrsab._runtime.compile import DRIVER, FAST_TANH, FLAGS
    from wmrsab._runtime.generated import generated_dir

    for name in ("wmrsab_model.h", "wmrsab_variants.h"):
        shutil.copy(generated_dir() / name, tmp_path / name)
    layout = (generated_dir() / "wmrsab_layout.h").read_text()
    defines = [f for f in FLAGS if f.startswith("-D")]
    cmd = ["gcc", "-fsyntax-only", *defines, "-include", str(FAST_TANH), f"-I{tmp_path}", str(DRIVER)]
    (tmp_path / "wmrsab_layout.h").write_text(layout)
    assert subprocess.run(cmd, capture_output=True, text=True).returncode == 0
    (tmp_path / "wmrsab_layout.h").write_text(
        layout.replace("#define WMRSAB_N_MEASURED 5", "#define WMRSAB_N_MEASURED 6")
    )
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode != 0 and "wmrsab_measures_five" in proc.stderr
    no_order = [c for c in cmd if not c.startswith("-DWMRSAB_PP_ORDER")]
    proc = subprocess.run(no_order, capture_output=True, text=True)
    assert proc.returncode != 0 and "WMRSAB_PP_ORDER" in proc.stderr
