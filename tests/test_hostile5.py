"""Hostile input, round 5 (issue 33, our own): every file wmrsab reads back goes through one reader
(wmrsab.readback), so a damaged run folder, journal, sweep part or export marker is one line naming
the file and the field, exit 2; scheduler addresses are parsed before anything runs; fields that
other fields constrain are refused at the spec check; a run that diverges at once ends as exit 4
with its files. Each case is one a careless or hostile user made in the round (CHANGELOG)."""

from __future__ import annotations

import json
import re
import shutil

import pytest
from conftest import run_cli

from wmrsab.errors import DamagedFile, ScenarioError


@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run") / "r"
    scenario = folder.parent / "s.toml"
    scenario.write_text("[simulation]\nT = 1.0\n")
    assert run_cli("simulate", "--scenario", scenario, "--out", folder).returncode == 0
    return folder


def _rows(text: str) -> list[list[str]]:
    return [r.split(",") for r in text.splitlines()]


def _joined(rows: list[list[str]]) -> str:
    return "\n".join(",".join(r) for r in rows) + "\n"


def _cell(i: int, j: int, value: str):
    def change(text: str) -> str:
        rows = _rows(text)
        rows[i][j] = value
        return _joined(rows)

    return change


def _dup_header(text: str) -> str:
    rows = _rows(text)
    rows[0][2] = rows[0][1]
    return _joined(rows)


def _json_set(key: str, value):
    return lambda text: json.dumps({**json.loads(text), key: value})


DAMAGED_RUNS = [
    ("indices.json", lambda s: "{}", "indices.json: damaged, the file: 'status' is missing"),
    ("indices.json", _json_set("indices", {"e1": "x"}), "indices.e1: must be number or null, got 'x'"),
    ("indices.json", _json_set("indices", []), "indices: must be object, got []"),
    ("indices.json", _json_set("dense", {"peak_abs_U": "x"}), "dense.peak_abs_U: must be number or null"),
    ("indices.json", _json_set("initial_q", [1, 2]), "initial_q: must hold at least 3 items, got 2"),
    ("indices.json", _json_set("status", None), "status: must be one of ok, diverged, got None"),
    ("indices.json", lambda s: s[: len(s) // 2], "indices.json: damaged, not JSON"),
    ("scenario.json", lambda s: "[]", "scenario.json: damaged, the file: must be object"),
    ("scenario.json", _json_set("gains", {"k3": "x"}), "scenario.json: gains.k3: expected a number"),
    ("scenario.json", lambda s: "", "scenario.json: damaged, not JSON"),
    ("series.csv", lambda s: "", "series.csv: damaged, unreadable as a series file"),
    ("series.csv", lambda s: s.splitlines()[0] + "\n", "a header and no rows"),  # and numpy's warning
    ("series.csv", lambda s: "s" + s[1:], "the header must name t first and each column once"),
    ("series.csv", _dup_header, "each column once"),
    ("series.csv", _cell(3, 2, "abc"), "could not convert string 'abc'"),
    ("series.csv", _cell(3, 0, "nan"), "t is not finite in row 4"),
    ("series.csv", lambda s: s + "\n".join(s.splitlines()[1:4]) + "\n", "t does not increase at row"),  # appended
    ("series.csv", lambda s: s[:-7], "its last line is cut short"),  # was loaded as a shorter number
    ("series.csv", lambda s: "\n".join(s.splitlines()[:10]) + "\n", "its t spans [0, 0.4] s"),  # rows cut away
    ("series.csv", lambda s: "\ufeff" + s, "the header must name t first"),
]  # fmt: skip


@pytest.mark.parametrize("name, change, needle", DAMAGED_RUNS)
def test_a_damaged_run_folder_is_one_line_naming_the_file_and_field(tmp_path, a_run, name, change, needle):
    from wmrsab.result import Result

    folder = tmp_path / "r"
    shutil.copytree(a_run, folder)
    (folder / name).write_text(change((folder / name).read_text()))
    with pytest.raises(DamagedFile) as exc:
        Result.load(folder)
    message = str(exc.value)
    assert needle in message and str(folder / name) in message and "\n" not in message, message


@pytest.mark.parametrize(
    "change",
    [
        lambda s: s.replace("\n", "\r\n"),  # a file saved on Windows
        _cell(3, 2, "inf"),  # a diverged series holds inf
    ],
)
def test_a_run_folder_as_other_tools_save_it_still_loads(tmp_path, a_run, change):
    from wmrsab.result import Result

    folder = tmp_path / "r"
    shutil.copytree(a_run, folder)
    path = folder / "series.csv"
    path.write_bytes(change(path.read_text()).encode())
    assert len(Result.load(folder).t) == len(Result.load(a_run).t)


def test_plot_on_a_damaged_run_folder_exits_2_and_a_diverged_one_plots(tmp_path, a_run):
    folder = tmp_path / "r"
    shutil.copytree(a_run, folder)
    (folder / "series.csv").write_text((folder / "series.csv").read_text()[:-7])
    proc = run_cli("plot", folder, "--out", tmp_path / "f")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "cut short" in proc.stderr
    scenario = tmp_path / "d.toml"
    scenario.write_text("[simulation]\nT = 1.0\n[initial]\nq = [1e200, 0.0, 0.0]\n")
    proc = run_cli("simulate", "--scenario", scenario, "--out", tmp_path / "d")
    assert proc.returncode == 4 and "warning" not in proc.stderr, proc.stderr  # numpy's "All-NaN slice" leaked
    assert run_cli("plot", tmp_path / "d", "--out", tmp_path / "f").returncode == 0


# --- a tune's folder -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def a_tune(tmp_path_factory):
    from wmrsab.tune import from_dict, run

    spec = from_dict(
        {
            "base": {"simulation": {"T": 1.0}},
            "search": {"gains.k3": {"low": 30.0, "high": 90.0}},
            "objective": {"minimize": ["e1"]},
            "tune": {"trials": 2, "mujoco": False, "baseline": False},
        },
        "spec.toml",
    )
    out = tmp_path_factory.mktemp("tune") / "t"
    run(spec, out)
    return out, spec


def _storage(folder, spec):
    from wmrsab.tune.study import Folder

    held = Folder(folder, spec)
    try:
        return held.storage()
    finally:
        held.close()


@pytest.mark.parametrize(
    "file, change, needle",
    [
        ("tune.json", lambda b: b"[]", "tune.json: damaged, the file: must be object"),
        ("tune.json", lambda b: b'{"digest": 5}', "tune.json: damaged, digest: must be string, got 5"),
        ("tune.json", lambda b: b"\xff\xfe", "tune.json: damaged, unreadable"),
        ("journal.log", lambda b: b + b"\n\n", "is not JSON"),
        ("journal.log", lambda b: b + b"[1, 2]\n", "the file: must be object, got [1, 2]"),  # an AttributeError
        ("journal.log", lambda b: b + b'{"op_code": "4", "worker_id": "x"}\n', "op_code: must be integer, got '4'"),
        # Optuna's replay skipped it silently and the tune resumed
        ("journal.log", lambda b: b + b'{"op_code": 6, "worker_id": "x", "trial_id": 999, "state": 1}\n',
         "trial_id: 999 names no trial created before it"),
    ],
)  # fmt: skip
def test_a_damaged_tune_folder_is_one_line_naming_the_file(tmp_path, a_tune, file, change, needle):
    folder, spec = a_tune
    out = tmp_path / "t"
    shutil.copytree(folder, out)
    (out / file).write_bytes(change((out / file).read_bytes()))
    with pytest.raises(DamagedFile) as exc:
        _storage(out, spec)
    assert needle in str(exc.value) and str(out / file) in str(exc.value), exc.value


@pytest.mark.parametrize(
    "change",
    [
        lambda b: b"",  # nothing written yet
        lambda b: b[:-5],  # a kill in the middle of the last line
        lambda b: b.replace(b"\n", b"\r\n"),
    ],
)
def test_a_journal_a_tune_can_resume_from_is_accepted(tmp_path, a_tune, change):
    folder, spec = a_tune
    out = tmp_path / "t"
    shutil.copytree(folder, out)
    (out / "journal.log").write_bytes(change((out / "journal.log").read_bytes()))
    assert _storage(out, spec) is not None


# --- a sweep's folder ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def a_sweep(tmp_path_factory):
    from wmrsab.sweep import execute
    from wmrsab.sweep.spec import from_dict

    sweep = from_dict({"base": {"simulation": {"T": 1.0}}, "grid": {"gains.k3": [35, 70]}}, "spec.toml")
    out = tmp_path_factory.mktemp("sweep") / "s"
    execute(sweep, out, workers=1)
    return out, sweep


def _part(change):
    def rewrite(out):
        import pyarrow.parquet as pq

        (path,) = sorted((out / "parts").glob("part-*.parquet"))[:1]
        table = pq.read_table(path)
        pq.write_table(change(table).replace_schema_metadata(table.schema.metadata), path)

    return rewrite


def _column(name, values):
    import pyarrow as pa

    return lambda t: t.set_column(t.column_names.index(name), name, pa.array(values(t.column(name).to_pylist())))


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda out: (out / "sweep.json").write_text('{"digest": "x"}'), "sweep.json: damaged, the file: 'files' is missing"),
        (lambda out: (out / "sweep.json").write_text('{"digest": "x", "files": [], "runs": -1}'), "runs: must be at least 0"),
        (_part(_column("run", lambda v: [str(x) for x in v])), "damaged, no integer column run"),
        (_part(_column("run", lambda v: [x + 100 for x in v])), "damaged, run numbers outside 0..1"),
        (_part(lambda t: t.drop_columns(["run"])), "damaged, no column run"),
        (_part(lambda t: t.drop_columns(["e1"])), "damaged, no column e1"),  # its rows were read as e1 = null
        (_part(_column("e1", lambda v: [str(x) for x in v])), "its parts disagree on their columns"),
        (lambda out: (out / "parts" / "part-9999999.parquet").write_text("junk"), "part-9999999.parquet: damaged"),
    ],
)  # fmt: skip
@pytest.mark.smoke
def test_a_damaged_sweep_folder_is_one_line_naming_the_file(tmp_path, a_sweep, damage, needle):
    from wmrsab.sweep.run import Store

    folder, sweep = a_sweep
    out = tmp_path / "s"
    shutil.copytree(folder, out)
    damage(out)
    with pytest.raises(DamagedFile, match=re.escape(needle)):
        store = Store(out, sweep)
        store.done()
        store.results()


# --- an export's marker --------------------------------------------------------------------------


def _fake_export(tmp_path, **marker):
    (tmp_path / "wmrsab_controller.h").write_text("typedef double wmrsab_real;\n")
    info = {"precision": "double", "period": 0.002, "complete": True, "params": ["U_max"], **marker}
    (tmp_path / "wmrsab-export.json").write_text(json.dumps(info))
    return tmp_path


@pytest.mark.parametrize(
    "marker, needle",
    [
        ({"period": 0}, "period: must be above 0, got 0"),
        ({"params": "p"}, "params: must be array"),
        ({"params": []}, "params: must hold at least 1 items"),
        ({"complete": False}, "complete: must be True, got False"),  # an export that failed or was stopped
        ({"precision": "quad"}, "precision: must be one of double, single"),
    ],
)
def test_a_damaged_export_marker_is_one_line_naming_the_field(tmp_path, marker, needle):
    from wmrsab.exported import read_marker

    with pytest.raises(DamagedFile, match=re.escape(needle)):
        read_marker(_fake_export(tmp_path, **marker))
    assert read_marker(_fake_export(tmp_path))["precision"] == "double"


# --- scheduler addresses, constrained fields -----------------------------------------------------


@pytest.mark.parametrize(
    "address, needle",
    [
        ("", "empty"),  # ran on this machine, as if none were given
        ("tcp://:8786", "no host"),  # these three waited 10 s for a scheduler that cannot exist
        ("tcp://localhost:99999", "port 99999: 1..65535"),
        ("tcp://localhost:-1", "port -1"),
        ("inproc://x", "missing port number"),
        ("tcp://localhost", "missing port number"),
        ("tcp://[::1", "invalid address"),
    ],
)
def test_a_scheduler_address_is_parsed_before_anything_runs(tmp_path, address, needle):
    pytest.importorskip("distributed")
    from wmrsab.sweep.workers import scheduler_address

    with pytest.raises(ScenarioError, match=re.escape(needle)):
        scheduler_address(address)
    spec = tmp_path / "s.toml"
    spec.write_text('[base.simulation]\nT = 1.0\n[grid]\n"gains.k3" = [35]\n')
    proc = run_cli("sweep", spec, "--out", tmp_path / "o", "--scheduler", address)
    assert proc.returncode == 2 and needle in proc.stderr and not (tmp_path / "o").exists(), proc.stderr


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "localhost:1", "tls://[::1]:443"])
def test_a_well_formed_scheduler_address_passes(address):
    pytest.importorskip("distributed")
    from wmrsab.sweep.workers import scheduler_address

    assert scheduler_address(address) == address


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"search": {"simulation.T": {"low": 1.0, "high": 2.0}}}, '[search] "simulation.T": cannot be searched'),
        ({"search": {"simulation.sample": {"low": 0.01, "high": 0.05}}}, '"simulation.sample": cannot be searched'),
        # trial 0 found it, and the line named no file
        ({"base": {"simulation": {"T": 1.0}, "controller": {"period": 2.0}}}, "spec.toml (case base): controller.period"),
    ],
)  # fmt: skip
def test_a_field_other_fields_constrain_is_refused_at_the_spec_check(change, needle):
    from wmrsab.tune import from_dict

    data = {
        "base": {"simulation": {"T": 1.0, "h_max": 0.005}},
        "search": {"gains.k3": {"low": 30.0, "high": 90.0}},
        "objective": {"minimize": ["e1"]},
        "tune": {"trials": 2, "mujoco": False, "baseline": False},
    }
    with pytest.raises(ScenarioError, match=re.escape(needle)):
        from_dict({**data, **change}, "spec.toml")


# the modules that parse a file of their own: inputs a user writes (their own checks name the file and
# field) and generated/ (checked against its manifest's hashes before use)
OWN_PARSERS = {
    "reference.py": "a path CSV the user gives",
    "scenario.py": "a scenario TOML the user gives",
    "_runtime/generated.py": "generated/model.json and manifest.json, hash-checked",
}
PARSING = re.compile(r"pq\.read_|pd\.read_|json\.loads?\(|np\.loadtxt|csv\.reader|tomllib\.load")


@pytest.mark.smoke
def test_every_file_read_back_goes_through_the_one_reader():
    from conftest import ROOT

    package = ROOT / "wmrsab"
    elsewhere = sorted(
        str(path.relative_to(package))
        for path in package.rglob("*.py")
        if path.name != "readback.py" and PARSING.search(path.read_text())
    )
    assert elsewhere == sorted(OWN_PARSERS), "parse it with wmrsab.readback (a Shape beside its writer)"


def test_reproduce_refuses_a_tune_budget_below_one_before_any_run(tmp_path):
    proc = run_cli("reproduce", "--out", tmp_path / "r", "--tune-trials", "0")
    assert proc.returncode == 2 and proc.stderr == "wmrsab: error: --tune-trials must be >= 1\n", proc.stderr
    assert not (tmp_path / "r").exists()  # it checked before the first of the report's runs
