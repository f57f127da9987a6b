"""The third round of hostile inputs (issue 22): stale answers, files, sweeps and compare."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_cli, seeded_cache

ROOT = Path(__file__).resolve().parent.parent
CSV = ROOT / "examples" / "logged-path.csv"


def cli(*args, cwd=ROOT, env=None):
    return run_cli(*args, cwd=cwd, env=env)


def one_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def _sweep_spec(folder: Path, k3: list[float], csv: str = "p.csv") -> Path:
    spec = folder / "spec.toml"
    spec.write_text(
        f'[base.reference]\nshape = "file"\npath = "{csv}"\n[base.simulation]\nT = 5.0\n'
        f'[base.initial]\nq = [0.0, -0.2, 0.0]\n[grid]\n"gains.k3" = {k3}\n'
    )
    return spec


def test_a_csv_in_a_sweep_spec_is_read_from_the_spec_s_folder_not_the_working_directory(tmp_path):
    from wmrsab.sweep.spec import load_spec

    specs, work = tmp_path / "specs", tmp_path / "work"
    specs.mkdir()
    work.mkdir()
    shutil.copy(CSV, specs / "p.csv")
    (work / "p.csv").write_text("t,x,y\n" + "".join(f"{t},{0.1 * t},1\n" for t in range(120)))  # a decoy
    spec = _sweep_spec(specs, [70.0])
    old = os.getcwd()
    try:
        os.chdir(work)
        sweep = load_spec(Path("..") / "specs" / "spec.toml")
    finally:
        os.chdir(old)
    assert sweep.base.reference.path == str((specs / "p.csv").resolve())
    assert sweep.files == ((str((specs / "p.csv").resolve()), _sha(specs / "p.csv")),)
    assert spec.is_file()


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_resume_after_the_csv_changed_is_refused_and_a_finished_sweep_too(tmp_path):
    shutil.copy(CSV, tmp_path / "p.csv")
    spec = _sweep_spec(tmp_path, [70.0, 35.0])
    out = tmp_path / "o"
    assert cli("sweep", str(spec), "--out", str(out), "--workers", "1").returncode == 0
    text = (tmp_path / "p.csv").read_text()
    assert "\n0.100000,0.020000," in text
    (tmp_path / "p.csv").write_text(text.replace("\n0.100000,0.020000,", "\n0.100000,0.021000,", 1))  # one sample moved
    proc = cli("sweep", str(spec), "--out", str(out), "--workers", "1")
    assert proc.returncode == 2
    assert "p.csv changed since this sweep's rows were computed" in one_line(proc)


def test_parts_of_another_spec_are_not_adopted_when_sweep_json_is_gone(tmp_path):
    shutil.copy(CSV, tmp_path / "p.csv")
    out = tmp_path / "o"
    assert cli("sweep", str(_sweep_spec(tmp_path, [35.0, 70.0])), "--out", str(out), "--workers", "1").returncode == 0
    (out / "sweep.json").unlink()
    proc = cli("sweep", str(_sweep_spec(tmp_path, [1.0, 2.0])), "--out", str(out), "--workers", "1")
    assert proc.returncode == 2 and "rows of another spec" in one_line(proc)


def test_a_bad_reference_in_a_sweep_is_refused_before_any_run_naming_spec_and_run(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[base.reference]\nshape = "circle"\n[grid]\n"reference.v_ref" = [0.2, 0.1, 0.0]\n')
    proc = cli("sweep", str(spec), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    line = one_line(proc)
    assert f"{spec} (run 2): reference.v_ref" in line
    assert not (tmp_path / "o" / "parts").exists() or not list((tmp_path / "o" / "parts").iterdir())


def test_a_huge_integer_as_a_monte_carlo_bound_is_one_line(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[monte_carlo]\nruns = 2\n[monte_carlo.fields]\n"robot.m_c" = { percent = ' + "9" * 400 + " }\n")
    proc = cli("sweep", str(spec), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "a 400-digit integer" in one_line(proc)


def test_a_csv_with_a_byte_order_mark_is_read(tmp_path):
    import wmrsab

    csv = tmp_path / "bom.csv"
    csv.write_bytes(b"\xef\xbb\xbf" + CSV.read_bytes())
    sc = wmrsab.paper_scenario(reference={"shape": "file", "path": str(csv)})
    from wmrsab.reference import build

    assert build(sc).n_pieces > 0


def test_a_symlink_loop_and_an_overlong_name_are_one_line(tmp_path):
    loop = tmp_path / "loop.csv"
    loop.symlink_to(tmp_path / "loop.csv")
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[reference]\nshape = "file"\npath = "{loop.name}"\n')
    proc = cli("simulate", "--scenario", str(scenario), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "reference.path" in one_line(proc)
    proc = cli("simulate", "--scenario", str(tmp_path / ("x" * 300 + ".toml")), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "name too long" in one_line(proc).lower()


def test_compare_marks_a_diverged_run_exits_4_and_writes_valid_json(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text("[simulation]\nT = 5.0\n[asgrc]\nG = [1e7, 1e7]\n")  # ASGRC blows up at h = 2 ms
    proc = cli("compare", "--scenario", str(scenario), "--json", cwd=tmp_path)
    assert proc.returncode == 4, proc.stderr
    body = json.loads(proc.stdout)
    assert body["status"]["table7"]["ASGRC"] == "diverged" and body["status"]["table5"]["ASMDAC"] == "ok"
    assert all(v is None for v in body["table7"]["ASGRC"].values())
    proc = cli("compare", "--scenario", str(scenario), "--out", str(tmp_path / "c"), cwd=tmp_path)
    assert proc.returncode == 4
    (row,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("│ ASGRC")]
    assert row.count("diverged") == 4
    saved = json.loads((tmp_path / "c" / "comparison.json").read_text())  # strict: no bare NaN
    assert saved["status"]["table7"]["ASGRC"] == "diverged"


def test_compare_says_that_motor_keys_reach_the_proposed_controller_only(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text("[simulation]\nT = 2.0\n[motor]\nR_m = 2.0\n")
    proc = cli("compare", "--scenario", str(scenario), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if "warning" in ln]
    assert "motor.R_m set: they apply to the proposed controller only" in line


@pytest.mark.parametrize("command", [["sweep", "SPEC", "--out", "OUT"], ["compare", "--json"]])
def test_a_closed_pipe_ends_quietly(command, tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[base.simulation]\nT = 2.0\n[grid]\n"gains.k3" = [70.0, 35.0]\n')
    args = " ".join(str(spec) if a == "SPEC" else str(tmp_path / "o") if a == "OUT" else a for a in command)
    proc = subprocess.run(
        f"{sys.executable} -m wmrsab.cli {args} | head -c 1", shell=True, cwd=tmp_path, capture_output=True, text=True
    )
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr


@pytest.mark.slow(reason="a sweep interrupted while its workers run")
def test_ctrl_c_on_a_sweep_stops_the_workers_at_once_and_keeps_what_finished(tmp_path):
    import signal
    import time

    import pandas as pd

    spec = tmp_path / "s.toml"
    spec.write_text(
        # about 15 s of runs on 2 cores (T = 20 s ran all 300 before the signal on an idle machine)
        '[base.simulation]\nT = 200.0\n[grid]\n"gains.k3" = [' + ", ".join(str(30 + k) for k in range(300)) + "]\n"
    )
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "wmrsab.cli", "sweep", str(spec), "--out", str(out), "--workers", "2"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    deadline = time.perf_counter() + 120
    while not list((out / "parts").glob("part-*.parquet")) if (out / "parts").exists() else True:
        assert time.perf_counter() < deadline and proc.poll() is None
        time.sleep(0.05)
    sent = time.perf_counter()
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=60)
    took = time.perf_counter() - sent
    assert proc.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert took < 3.0, took  # the running batches are stopped, not run to their end
    saved = pd.concat([pd.read_parquet(p) for p in (out / "parts").glob("part-*.parquet")])
    assert 0 < len(saved) < 300 and saved["run"].is_unique
    # the rerun computes only the rest, and nothing twice
    again = cli("sweep", str(spec), "--out", str(out), "--workers", "2")
    assert again.returncode == 0, again.stderr
    rows = pd.read_parquet(out / "results.parquet")
    assert sorted(rows["run"]) == list(range(300))


def test_a_folder_where_series_csv_goes_is_one_line(tmp_path):
    (tmp_path / "o" / "series.csv").mkdir(parents=True)
    proc = cli("simulate", "--out", str(tmp_path / "o"))
    assert proc.returncode == 1 and one_line(proc).endswith("series.csv: Is a directory")


def test_a_file_size_limit_while_writing_is_one_line(tmp_path):
    proc = subprocess.run(
        f"ulimit -f 64; {sys.executable} -m wmrsab.cli simulate --out {tmp_path / 'o'}",
        shell=True, cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 1 and "File too large" in one_line(proc)


def test_a_deleted_working_folder_is_one_line(tmp_path):
    gone = tmp_path / "gone"
    gone.mkdir()
    proc = subprocess.run(
        f"cd {gone} && rmdir {gone} && {sys.executable} -m wmrsab.cli simulate --out {tmp_path / 'o'}",
        shell=True, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    assert proc.returncode == 1 and "the working folder no longer exists" in one_line(proc)


@pytest.mark.slow(reason="a compile of the generated C")
def test_a_garbage_library_with_a_matching_hash_is_one_line(tmp_path):
    from wmrsab._runtime.compile import _digest, compiled_library
    from wmrsab._runtime.generated import generated_dir

    env = {"WMRSAB_CACHE": str(seeded_cache(tmp_path / "cache"))}
    probe = cli("simulate", "--scenario", str(_short(tmp_path)), "--out", str(tmp_path / "o"), env=env)
    assert probe.returncode == 0, probe.stderr
    old = os.environ.get("WMRSAB_CACHE")
    os.environ["WMRSAB_CACHE"] = env["WMRSAB_CACHE"]
    try:
        lib = compiled_library(generated_dir())
    finally:
        os.environ.pop("WMRSAB_CACHE") if old is None else os.environ.__setitem__("WMRSAB_CACHE", old)
    lib.write_bytes(b"not a shared library")
    lib.with_suffix(".sha256").write_text(_digest(lib) + "\n")
    proc = cli("simulate", "--scenario", str(_short(tmp_path)), "--out", str(tmp_path / "o2"), env=env)
    assert proc.returncode == 3 and "cannot be loaded" in one_line(proc) and "to rebuild it" in one_line(proc)


def _short(tmp_path: Path) -> Path:
    f = tmp_path / "short.toml"
    f.write_text("[simulation]\nT = 1.0\n")
    return f


def _two_run_spec(tmp_path: Path) -> Path:
    spec = tmp_path / "two.toml"
    spec.write_text('[base.simulation]\nT = 1.0\n[grid]\n"gains.k3" = [70.0, 35.0]\n')
    return spec


def test_a_truncated_part_is_one_line_naming_it(tmp_path):
    out = tmp_path / "o"
    assert cli("sweep", str(_two_run_spec(tmp_path)), "--out", str(out), "--workers", "1").returncode == 0
    (part,) = list((out / "parts").glob("part-*.parquet"))[:1] or [None]
    part.write_bytes(part.read_bytes()[:40])
    proc = cli("sweep", str(_two_run_spec(tmp_path)), "--out", str(out), "--workers", "1")
    assert proc.returncode == 2 and f"{part}: damaged" in one_line(proc)


@pytest.mark.parametrize("what", ["parts_is_a_file", "lock_is_a_folder", "out_name_too_long"])
def test_a_damaged_sweep_folder_is_one_line(what, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    if what == "parts_is_a_file":
        (out / "parts").write_text("x")
    elif what == "lock_is_a_folder":
        (out / ".lock").mkdir()
    else:
        out = tmp_path / ("o" * 300)
    proc = cli("sweep", str(_two_run_spec(tmp_path)), "--out", str(out), "--workers", "1")
    assert proc.returncode == 1, proc.stderr
    assert one_line(proc).startswith("wmrsab: error: ")
