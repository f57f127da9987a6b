"""Hostile input, round 4 (issue 33): each reproducer gets one line naming the cause and its exit code."""

from __future__ import annotations

import re

import pytest
from conftest import ROOT, run_cli


@pytest.mark.parametrize("address", ["tcp://localhost", "foo://host:1", "not-a-url"])
@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_malformed_scheduler_address_is_one_line_and_exit_2(tmp_path, address, command):
    pytest.importorskip("distributed")
    spec = ROOT / "examples" / ("sweep-ics.toml" if command == "sweep" else "tune-pareto.toml")
    proc = run_cli(command, spec, "--out", tmp_path / "o", "--scheduler", address)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and f"--scheduler {address}: not a Dask scheduler address" in last, proc.stderr
    assert "Traceback" not in proc.stderr


def _spec(search: dict) -> dict:
    return {
        "base": {"simulation": {"T": 2.0}},
        "search": search,
        "objective": {"minimize": ["e1"]},
        "tune": {"trials": 2, "mujoco": False, "baseline": False},
    }


@pytest.mark.parametrize(
    "search, needle",
    [
        ({"controller.seed": {"low": 0, "high": 1e30}}, "within +-2^53"),  # it died writing trials.parquet
        ({"controller.period": {"low": 0.001, "high": 0.01}}, "cannot be searched"),  # trial 0 was refused mid-run
    ],
)
def test_a_search_the_trials_cannot_hold_is_refused_before_any_run(search, needle):
    from wmrsab.errors import ScenarioError
    from wmrsab.tune import from_dict

    with pytest.raises(ScenarioError, match=re.escape(needle)) as exc:
        from_dict(_spec(search), "spec.toml")
    assert str(exc.value).startswith("spec.toml [search]") and "\n" not in str(exc.value)
