"""Seeded model draws: the "random" design (independent draws) and the "lhs" design (a Latin
hypercube: each field's range cut into n equal-probability strata, one draw in each)."""

import math

import numpy as np
import pytest

from wmrsab.errors import ScenarioError
from wmrsab.scenario import Scenario
from wmrsab.sweep.spec import from_dict, seeded_draws
from wmrsab.tune.spec import from_dict as tune_from_dict

FIELDS = {"robot.m_c": {"percent": 20}, "motor.K_m": {"uniform": [0.2, 0.3]}, "motor.R_m": {"normal": [1.6, 0.1]}}


def _strata(values, lo, hi, n):
    return sorted(int((v - lo) / (hi - lo) * n) for v in values)


def test_lhs_puts_one_draw_in_each_stratum_of_every_field():
    n = 8
    draws = seeded_draws("t", FIELDS, n, 5, Scenario(), design="lhs")
    by_key = {f.key: [d[f] for d in draws] for f in draws[0]}
    assert _strata(by_key["m_c"], 32 * 0.8, 32 * 1.2, n) == list(range(n))
    assert _strata(by_key["K_m"], 0.2, 0.3, n) == list(range(n))
    # the normal field through its inverse CDF: one draw in each of n equal-probability bands
    from scipy.stats import norm

    assert sorted(int(u * n) for u in norm.cdf(by_key["R_m"], 1.6, 0.1)) == list(range(n))


def test_random_draws_do_not_stratify_so_the_check_above_can_fail():
    n = 8
    draws = seeded_draws("t", FIELDS, n, 5, Scenario(), design="random")
    m = [d[f] for d in draws for f in d if f.key == "m_c"]
    assert _strata(m, 32 * 0.8, 32 * 1.2, n) != list(range(n))


def test_lhs_is_seeded_and_stays_within_the_ranges():
    a = seeded_draws("t", FIELDS, 6, 1, Scenario(), design="lhs")
    b = seeded_draws("t", FIELDS, 6, 1, Scenario(), design="lhs")
    c = seeded_draws("t", FIELDS, 6, 2, Scenario(), design="lhs")
    assert a == b and a != c
    for d in a:
        values = {f.key: v for f, v in d.items()}
        assert 25.6 <= values["m_c"] <= 38.4 and 0.2 <= values["K_m"] <= 0.3 and math.isfinite(values["R_m"])


def test_the_random_design_is_unchanged_by_the_design_option():
    """Old specs keep their draws: "random" is the default and draws as it always did."""
    rng = np.random.default_rng(3)
    expected = [rng.uniform(32 * 0.9, 32 * 1.1) for _ in range(4)]
    got = [d[f] for d in seeded_draws("t", {"robot.m_c": {"percent": 10}}, 4, 3, Scenario()) for f in d]
    assert got == expected


def test_a_tune_and_a_sweep_take_the_design_and_refuse_an_unknown_one():
    tune = {
        "cases": {"uncertainty": {"samples": 4, "seed": 1, "design": "lhs", "fields": {"motor.K_m": {"percent": 20}}}},
        "search": {"gains.k3": {"low": 1.0, "high": 100.0}},
        "objective": {"minimize": ["e1"]},
    }
    spec = tune_from_dict(tune, "t.toml")
    k_m = sorted(c.scenario.motor.K_m for c in spec.cases)
    assert _strata(k_m, 0.26 * 0.8, 0.26 * 1.2, 4) == [0, 1, 2, 3]
    sweep = from_dict({"monte_carlo": {"runs": 5, "design": "lhs", "fields": {"robot.m_c": {"percent": 10}}}}, "s")
    assert _strata([sc.robot.m_c for sc in sweep.scenarios], 32 * 0.9, 32 * 1.1, 5) == [0, 1, 2, 3, 4]
    tune["cases"]["uncertainty"]["design"] = "sobol"
    with pytest.raises(ScenarioError, match=r"uncertainty.*design must be one of 'random', 'lhs', got 'sobol'"):
        tune_from_dict(tune, "t.toml")
    with pytest.raises(ScenarioError, match=r"monte_carlo.*design"):
        from_dict({"monte_carlo": {"runs": 2, "design": 3, "fields": {"robot.m_c": {"percent": 1}}}}, "s")
