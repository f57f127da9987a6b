"""Stale generated code is detected, by `python -m derive --check` and by the runtime."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _copy_tree(tmp_path):
    for name in ("derive", "generated", "wmrsab"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _derive_check(root):
    return subprocess.run(
        [sys.executable, "-m", "derive", "--check"],
        cwd=root,
        capture_output=True,
        text=True,
        env={"PYTHONHASHSEED": "0", "PATH": "/usr/bin:/bin"},
    )


def test_check_names_stale_files_after_an_unregenerated_edit(tmp_path):
    root = _copy_tree(tmp_path)
    plant = root / "derive" / "plant.py"
    src = plant.read_text()
    edited = src.replace("sym.f_v * rates,", "sym.f_v * rates + sym.f_v * rates.applyfunc(lambda r: r**3),")
    assert edited != src
    plant.write_text(edited)
    proc = _derive_check(root)
    assert proc.returncode == 1
    assert "derive/plant.py" in proc.stderr  # named from the recorded input hashes, without regenerating
    assert "Traceback" not in proc.stderr


@pytest.mark.slow(reason="a full derivation")
def test_check_names_output_files_that_differ_from_a_fresh_generation(tmp_path):
    root = _copy_tree(tmp_path)
    edited = root / "generated" / "numpy_model.py"
    edited.write_text(edited.read_text() + "\n# hand edit\n")
    typed = root / "wmrsab" / "_sections.py"  # the typed sections derive writes beside generated/
    typed.write_text(typed.read_text() + "\n# hand edit\n")
    proc = _derive_check(root)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "numpy_model.py" in proc.stderr and "wmrsab/_sections.py" in proc.stderr


@pytest.mark.parametrize(
    ("old", "new", "named"),
    [
        ("    k3: tuple[float, float] = (70.0, 70.0)\n", "    k3: tuple[float, float] = (60.0, 70.0)\n", "[gains] k3"),
        ('    U_max: float = 40.0\n    """voltage limit', '    """voltage limit', "[motor] U_max"),
    ],
)
def test_runtime_refuses_typed_sections_that_differ_from_the_table(tmp_path, old, new, named):
    """A default changed or a key removed by hand in wmrsab/_sections.py: one line, exit 3."""
    root = _copy_tree(tmp_path)
    typed = root / "wmrsab" / "_sections.py"
    src = typed.read_text()
    assert src.count(old) == 1
    typed.write_text(src.replace(old, new))
    proc = subprocess.run(
        [sys.executable, "-m", "wmrsab.cli", "simulate"], cwd=root, capture_output=True, text=True,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "WMRSAB_ANY_CHECKOUT": "1"},
    )  # fmt: skip
    assert proc.returncode == 3, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert named in line and "wmrsab/_sections.py" in line and "python -m derive" in line


def test_runtime_refuses_edited_generated_code(tmp_path):
    root = _copy_tree(tmp_path)
    c_file = root / "generated" / "wmrsab_model.c"
    c_file.write_text(c_file.read_text() + "\n/* hand edit */\n")
    code = "from wmrsab._runtime.generated import load_model\nload_model()"
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert proc.returncode != 0
    assert "wmrsab_model.c does not match" in proc.stderr


@pytest.mark.smoke
def test_runtime_refuses_a_derive_edit(tmp_path):
    root = _copy_tree(tmp_path)
    (root / "derive" / "sab.py").write_text((root / "derive" / "sab.py").read_text() + "\n# edit\n")
    proc = subprocess.run(
        [sys.executable, "-c", "from wmrsab._runtime.generated import load_model\nload_model()"],
        cwd=root,
        capture_output=True,
        text=True,
    )
    assert proc.returncode != 0 and "derive/sab.py changed" in proc.stderr


@pytest.mark.parametrize("module", ["wmrsab", "wmrsab.simulate", "wmrsab.cli"])
def test_runtime_never_imports_sympy(module):
    code = f"import sys, {module}\nassert 'sympy' not in sys.modules, 'sympy imported'"
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
