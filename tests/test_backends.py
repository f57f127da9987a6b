"""SymPy (lambdify) vs CasADi virtual machine vs compiled C at seeded random points."""

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from derive import closed_loop as CL
from derive import plant as P
from derive import reference as R
from derive import symbols as S
from wmrsab._runtime.compile import compiled_library
from wmrsab._runtime.generated import load_model

RTOL, ATOL = 1e-10, 1e-9  # same double arithmetic, different evaluation order


def _points(rng, n, model):
    base_x = rng.uniform(-1, 1, size=(n, len(model.state)))
    base_p = rng.uniform(0.2, 2.0, size=(n, len(model.params)))
    for name in ("eps_f", "eps_s"):
        base_p[:, model.params.index(name)] = 0.05  # smooth signs: no knife-edge at 0
    base_p[:, model.params.index("sat_on")] = 0.0
    base_p[:, model.params.index("path_on")] = np.arange(n) % 2  # circle and path references
    return base_x, base_p


@pytest.mark.parametrize("variant", ["derived", "printed"])
@pytest.mark.slow(reason="the CasADi virtual machine runs the loop interpreted")
def test_closed_loop_three_back_ends_agree(variant, rng):
    model = load_model()
    loop = CL.build(P.derived_variant() if variant == "derived" else P.printed_variant())
    t_sym = sp.Symbol("t", real=True)
    f_ref = sp.lambdify([t_sym, list(CL.PARAMS), list(R.D_DATA)], list(R.reference_values()), modules="numpy")
    f_sym = sp.lambdify([t_sym, list(CL.STATE), list(CL.PARAMS), list(S.REF_VALUES)], list(loop.rhs), modules="numpy")
    f_vm = ca.Function.load(str(model.root / "casadi" / f"closed_loop_{variant}.casadi"))
    f_c = ca.external(f"closed_loop_{variant}", str(compiled_library(model.root)))
    xs, ps = _points(rng, 10, model)
    for x, p in zip(xs, ps):
        t = float(rng.uniform(0, 100))
        d = rng.uniform(-1, 1, len(R.D_DATA))
        ref = np.array(f_sym(t, x, p, f_ref(t, p, d)), dtype=float)
        vm = np.asarray(f_vm(t, x, p, d)).ravel()
        cc = np.asarray(f_c(t, x, p, d)).ravel()
        np.testing.assert_allclose(vm, ref, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(cc, vm, rtol=RTOL, atol=ATOL)


def test_numpy_reference_module_agrees(rng):
    import importlib.util

    model = load_model()
    spec = importlib.util.spec_from_file_location("numpy_model", model.root / "numpy_model.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    f_vm = ca.Function.load(str(model.root / "casadi" / "closed_loop_derived.casadi"))
    xs, ps = _points(rng, 5, model)
    for k, (x, p) in enumerate(zip(xs, ps)):
        d = rng.uniform(-1, 1, len(model.reference_data)) * (k % 2)
        np.testing.assert_allclose(
            mod.closed_loop_derived(1.5, x, p, d), np.asarray(f_vm(1.5, x, p, d)).ravel(), rtol=RTOL, atol=ATOL
        )


def test_parameters_are_inputs_not_constants(rng):
    """Changing a value changes the output of the same compiled function (no recompilation)."""
    model = load_model()
    f_c = ca.external("closed_loop_derived", str(compiled_library(model.root)))
    xs, ps = _points(rng, 1, model)
    p2 = ps[0].copy()
    p2[model.params.index("m_c")] *= 2
    d = np.zeros(len(model.reference_data))
    assert not np.allclose(np.asarray(f_c(0.0, xs[0], ps[0], d)), np.asarray(f_c(0.0, xs[0], p2, d)))


def test_compiled_linear_part_matches_the_casadi_function(rng):
    """The driver's L(p, d0) (dense from the generated sparse C) equals the saved CasADi function's,
    for both SAB loops at perturbed parameters, and is empty for the torque-plant comparisons."""
    from wmrsab._runtime.engine import CompiledEngine, VMEngine
    from wmrsab.reference import build
    from wmrsab.scenario import Scenario, with_changes
    from wmrsab.simulate import parameter_vector

    model = load_model()
    compiled, vm = CompiledEngine(model), VMEngine(model)
    for k in range(3):
        sc = with_changes(Scenario(), {"robot": {"m_c": float(rng.uniform(10, 30))}, "motor": {"R_m": 1.0 + k}})
        p, ref = parameter_vector(sc), build(sc)
        for variant in model.variants:
            got, want = compiled.linear_part(variant, p, ref), vm.linear_part(variant, p, ref)
            assert got.shape == want.shape == (4, 4)
            np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)
            assert not np.allclose(got, np.triu(got))  # not transposed into another layout
    for variant, loop in model.comparison_loops.items():
        p = rng.uniform(0.5, 2.0, len(loop["params"]))
        assert compiled.linear_part(variant, p, build(Scenario())).shape == (0, 0)
