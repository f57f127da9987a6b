"""Checked by mypy in CI (`mypy wmrsab tests/typing`), not run: the scenario's sections are typed
for editors and type checkers (wmrsab/_sections.py, emitted by derive). A section or key typed Any
again makes mypy fail here."""

from typing import Literal, assert_type

from wmrsab.scenario import Gains, Scenario, with_changes

sc = Scenario()
assert_type(sc.simulation.T, float)
assert_type(sc.gains.k3, tuple[float, float])
assert_type(sc.gains.m1, int)
assert_type(sc.simulation.saturation, bool)
assert_type(sc.simulation.integrator, Literal["adaptive", "fixed"])
assert_type(sc.reference.points, tuple[tuple[float, float], ...])
assert_type(sc.gains, Gains)
assert_type(Gains(k3=(35.0, 35.0)).k3, tuple[float, float])
changed = with_changes(sc, {"gains": {"k3": 35.0}})
