"""ASMDAC (81)-(88) and ASGRC (89)-(93): the emitted laws against NumPy transcriptions of the
printed equations at seeded points, convergence from near starts, step halving, the JSON shape."""

import json
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

import wmrsab
from wmrsab._runtime.generated import load_model
from wmrsab.compare import Asgrc, Asmdac, _params, run_comparison

ROBOT = {"b": 0.1, "d": 0.265, "I_w": 8.0, "m_c": 32.0, "r_w": 0.125}


def _fn(name):
    return ca.Function.load(str(load_model().root / "casadi" / f"{name}.casadi"))


def _nominal(th, w):
    """The reduced model of a differential drive with its centre of mass d ahead of the axle."""
    m, I, d, b, r = ROBOT["m_c"], ROBOT["I_w"], ROBOT["d"], ROBOT["b"], ROBOT["r_w"]
    M0 = np.diag([m, I + m * d**2])
    C0 = np.array([[0.0, -m * d * w], [m * d * w, 0.0]])
    B0 = np.array([[1 / r, 1 / r], [-b / r, b / r]])  # columns: left, right wheel
    return M0, C0, B0


def _calm(sc):
    return wmrsab.with_changes(
        sc, {"robot": {"f_v": 0.0, "f_c": 0.0}, "disturbance": {"a1": [0.0] * 3, "b1": [0.0] * 3}}
    )


def _state(kind, rng):
    names = load_model().comparison_loops[kind]["state"]
    x = dict(zip(names, rng.uniform(-1, 1, len(names))))
    x["theta"], x["theta_ref"] = rng.uniform(-3, 3, 2)
    return x, np.array([x[n] for n in names])


D0 = np.zeros(len(load_model().reference_data))  # the circle: no path data


@pytest.mark.parametrize("seed", range(5))
def test_asmdac_matches_81_88_as_printed(seed):
    rng = np.random.default_rng(seed)
    g = Asmdac(printed_81=True)
    sc = _calm(wmrsab.paper_scenario())
    p = _params("asmdac", sc, g)
    x, xv = _state("asmdac", rng)
    x["k_hat"] = rng.uniform(0.0, 2.0)
    xv[list(x).index("k_hat")] = x["k_hat"]
    t = rng.uniform(0, 1)
    loop = load_model().comparison_loops["asmdac"]
    y = dict(zip(loop["outputs"], np.asarray(_fn("outputs_asmdac")(t, xv, p, D0)).ravel()))
    xdot = dict(zip(loop["state"], np.asarray(_fn("closed_loop_asmdac")(t, xv, p, D0)).ravel()))
    th = x["theta"]
    R = np.array([[math.cos(th), math.sin(th), 0], [-math.sin(th), math.cos(th), 0], [0, 0, 1]])
    e = R @ (np.array([x["x_ref"], x["y_ref"], x["theta_ref"]]) - np.array([x["x"], x["y"], th]))
    vr, wr = sc.reference.v_ref, sc.reference.w_ref
    eta2 = np.array(
        [vr * math.cos(e[2]) + g.k_d * x["xi1"], wr + g.k_e * vr * e[1] + g.k_f * vr * math.sin(e[2])]
    )  # (82)
    hd = np.array([x["v"], x["w"]])
    ec0 = np.array([x["ec0_1"], x["ec0_2"]])
    s = eta2 - hd - ec0 * math.exp(-g.beta * t)  # (86)
    ns = np.linalg.norm(s)
    sat = x["k_hat"] * s / ns if x["k_hat"] * ns >= g.zeta else x["k_hat"] ** 2 * s / g.zeta  # (87)
    M0, C0, B0 = _nominal(th, x["w"])
    Dh = np.array([x["D_hat1"], x["D_hat2"]])
    tau = np.linalg.solve(
        B0, M0 @ (np.linalg.solve(M0, C0 @ hd) + ec0 * math.exp(-g.beta * t) + eta2 + Dh + sat)
    )  # (81)
    np.testing.assert_allclose([y["tau1"], y["tau2"]], tau, rtol=1e-10, atol=1e-10)
    xi_dot = -g.Q * x["xi1"] + (g.P - x["xi1"]) * max(0, e[0]) - (g.N + x["xi1"]) * max(0, -e[0])  # (83)-(84)
    assert xdot["xi1"] == pytest.approx(xi_dot, rel=1e-10, abs=1e-12)
    assert xdot["k_hat"] == pytest.approx(g.gamma1 * (ns - g.gamma2 * x["k_hat"]), rel=1e-10, abs=1e-12)  # (88)
    # (85) on the nominal plant without friction or disturbance: the bracket is zero, D_hat' = L D_hat
    np.testing.assert_allclose([xdot["D_hat1"], xdot["D_hat2"]], [g.l1 * Dh[0], g.l2 * Dh[1]], rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("seed", range(8))
def test_asgrc_matches_89_92_as_printed(seed):
    rng = np.random.default_rng(100 + seed)
    g = Asgrc()
    sc = _calm(wmrsab.paper_scenario())
    p = _params("asgrc", sc, g)
    x, xv = _state("asgrc", rng)
    scale = rng.choice([0.2, 3.0])  # both sides of |e_f| = w
    for k in ("h1", "h1_ref", "v", "w"):
        x[k] *= scale
        xv[list(x).index(k)] = x[k]
    loop = load_model().comparison_loops["asgrc"]
    y = dict(zip(loop["outputs"], np.asarray(_fn("outputs_asgrc")(0.3, xv, p, D0)).ravel()))
    xdot = dict(zip(loop["state"], np.asarray(_fn("closed_loop_asgrc")(0.3, xv, p, D0)).ravel()))
    vr, wr = sc.reference.v_ref, sc.reference.w_ref
    e = np.array([x["h1"] - x["h1_ref"], x["theta"] - x["theta_ref"]])
    ed = np.array([x["v"] - vr, x["w"] - wr])
    ef = ed + np.array(g.Omega) * e
    z = np.r_[e, ed]
    nz, nef = np.linalg.norm(z), np.linalg.norm(ef)
    th = np.array([x["theta_hat0"], x["theta_hat1"], x["theta_hat2"]])
    rho = th[0] + th[1] * nz + th[2] * nz**2 + x["gamma_hat"]  # (91)
    dtau = rho * ef / nef if nef >= g.w else rho * ef / g.w  # (90)
    tau_h = -e - np.array(g.G) * ef - dtau  # (89)
    np.testing.assert_allclose([y["tau_h1"], y["tau_h2"]], tau_h, rtol=1e-10, atol=1e-10)
    _, _, B0 = _nominal(x["theta"], x["w"])
    np.testing.assert_allclose([y["tau1"], y["tau2"]], np.linalg.solve(B0, tau_h), rtol=1e-10, atol=1e-10)
    alpha = [*g.alpha, g.alpha3]
    if nef < g.w:  # (93)
        want = [0.0, 0.0, 0.0, 0.0]
    elif e @ ed > 0 or th.min() <= 0 or x["gamma_hat"] <= g.beta:  # (92), first case
        want = [alpha[j] * nz**j * nef for j in range(3)] + [alpha[3] * nef]
    else:
        want = [-alpha[j] * nz**j * nef for j in range(3)] + [-g.zeta * alpha[3] * nz**4]
    got = [xdot["theta_hat0"], xdot["theta_hat1"], xdot["theta_hat2"], xdot["gamma_hat"]]
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_asmdac_converges_from_a_near_start():
    sc = wmrsab.paper_scenario(ic=(2.2, -0.2, math.pi / 2))
    r = run_comparison("asmdac", sc, Asmdac())
    assert r.status == "ok"
    late = r.t > 60
    assert np.max(np.hypot(r["e_p1"], r["e_p2"])[late]) < 0.02
    assert np.max(np.abs(r["e_p3"][late])) < 0.05


def test_asgrc_converges_from_a_near_start():
    """ASGRC has no integral action or model feedforward: against friction it settles with a small
    constant offset of e (ultimately bounded), with ė -> 0; the disturbances widen the band."""
    sc = wmrsab.paper_scenario(ic=(2.0, 0.0, math.pi / 2 + 0.1))  # on the circle, heading off by 0.1 rad
    calm = wmrsab.with_changes(sc, {"disturbance": {"a1": [0.0] * 3, "b1": [0.0] * 3}})
    r = run_comparison("asgrc", calm, Asgrc())
    assert r.status == "ok"
    late = r.t > 50
    assert np.max(np.abs(np.c_[r["e1"], r["e2"]][late])) < 0.03
    assert np.max(np.abs(np.c_[r["edot1"], r["edot2"]][late])) < 1e-3
    r = run_comparison("asgrc", sc, Asgrc())
    assert r.status == "ok" and np.max(np.abs(np.c_[r["e1"], r["e2"]][r.t > 50])) < 0.1


@pytest.mark.slow(reason="the comparisons at 100 s, twice")
def test_comparison_indices_are_stable_when_the_step_is_halved():
    for kind, g, ic in (
        ("asmdac", Asmdac(), (-2.0, 5.0, 7 * math.pi / 4)),
        ("asgrc", Asgrc(), (1.0, -1.0, math.pi / 2)),
    ):
        sc = wmrsab.paper_scenario(ic=ic)
        a, b = run_comparison(kind, sc, g, 0.002).indices, run_comparison(kind, sc, g, 0.001).indices
        for k in a:
            if a[k] is not None:
                assert abs(a[k] - b[k]) <= 1e-3 * abs(b[k]), (kind, k, a[k], b[k])


@pytest.mark.smoke
def test_compare_json_has_exactly_the_documented_shape(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "wmrsab.cli", "compare", "--json", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert set(data) == {"table5", "table7", "status", "printed", "ratio"}
    printed, ratio, status = data.pop("printed"), data.pop("ratio"), data.pop("status")
    assert status == {"table5": {"proposed": "ok", "ASMDAC": "ok"}, "table7": {"proposed": "ok", "ASGRC": "ok"}}
    assert printed["table5"]["proposed"]["e1"] == 1.972 and printed["table7"]["ASGRC"]["e3"] == 0.012754
    # every ratio is the reproduced cell over the printed one, from this run
    for tab, rows in printed.items():
        for ctrl, cells in rows.items():
            for k, v in cells.items():
                rep = data[tab][ctrl][k]
                if v is None or rep is None:
                    assert ratio[tab][ctrl][k] is None
                else:
                    assert ratio[tab][ctrl][k] == pytest.approx(rep / v, rel=1e-12)
    assert set(data["table5"]) == {"proposed", "ASMDAC"} and set(data["table7"]) == {"proposed", "ASGRC"}
    for table in data.values():
        for idx in table.values():
            assert set(idx) == {"e1", "e2", "e3", "e4"}
    assert (
        data["table5"]["ASMDAC"]["e3"] is None
        and data["table7"]["ASGRC"]["e1"] is None
        and data["table7"]["ASGRC"]["e2"] is None
    )
    others = [
        v
        for t in data.values()
        for c, idx in t.items()
        for k, v in idx.items()
        if not (c == "ASMDAC" and k == "e3") and not (c == "ASGRC" and k in ("e1", "e2"))
    ]
    assert all(isinstance(v, float) and v > 0 for v in others)
    assert {p.name for p in tmp_path.iterdir()} >= {"fig11_asmdac.png", "fig12_asgrc.png", "comparison.json"}
