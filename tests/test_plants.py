"""The built-in plants (equations.md sections 1 and 9) against hand values and numpy.

* ``paper_numerical`` -- the numerical example (21), both readings of the radical;
* ``two_link_arm`` -- (22) with the paper's discretization (23), the consistent Euler
  one, and RK4 (checked against a fine-step scipy integration of (22));
* ``chain`` -- the scalable test plant of ``fsmc_sym.blocks.plant.chain``'s docstring.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import numpy_reference as npref
import pytest
from conftest import assert_close
from scipy.integrate import solve_ivp

from fsmc_sym import PlantError, make_plant
from fsmc_sym.blocks.plant import chain, paper_numerical, two_link_arm


def _step(plant, x, u) -> np.ndarray:
    return np.array(plant.step_function()(x, u)).ravel()


# ---------------------------------------------------------------------------
# paper_numerical (21)
# ---------------------------------------------------------------------------

def test_paper_numerical_hand_values_cbrt():
    # equations.md section 9 at x = [y1k, y1k1, y2k, y2k1] = [0.2, 0.1, 0.5, -0.008], u = [1, 2]:
    #   y1_{k+2} = y1k1^2 + (1.1 + 0.3 cos(2 y2k)) u1 = 0.01 + (1.1 + 0.3 cos(1.0)) * 1
    #            = 1.11 + 0.3 * 0.5403023058681398 = 1.11 + 0.16209069176044194
    #            = 1.2720906917604419
    #   y2_{k+2} = y2k + y1k1 + cbrt(y2k1) + 1.3 u2 + 0.3 cos(4 pi y1k)
    #            = 0.5 + 0.1 + cbrt(-0.008) + 2.6 + 0.3 cos(0.8 pi)
    #            = 0.5 + 0.1 - 0.2 + 2.6 - 0.3 * 0.8090169943749475
    #            = 3.0 - 0.24270509831248424 = 2.7572949016875157
    # The new state shifts each block: [y1k1, y1_{k+2}, y2k1, y2_{k+2}].
    P = paper_numerical(0.1)
    want = [0.1, 1.2720906917604419, -0.008, 2.7572949016875157]
    assert_close(_step(P, [0.2, 0.1, 0.5, -0.008], [1.0, 2.0]), want, rtol=1e-15,
                 what="paper_numerical step (cbrt)")
    # d = [0, 0.3 cos(4 pi y1k)] (section 9)
    assert_close(np.array(P.d([0.2, 0.1, 0.5, -0.008])).ravel(),
                 [0.0, -0.24270509831248424], rtol=1e-15, what="d(x)")


def test_paper_numerical_hand_values_cube():
    # Alternative reading y2k1^3: (-0.008)^3 = -5.12e-7 instead of cbrt(-0.008) = -0.2:
    #   y2_{k+2} = 0.5 + 0.1 - 5.12e-7 + 2.6 - 0.24270509831248424 = 2.9572943896875157
    # y1_{k+2} is unchanged: 1.2720906917604419.
    P = paper_numerical(0.1, root="cube")
    want = [0.1, 1.2720906917604419, -0.008, 2.9572943896875157]
    assert_close(_step(P, [0.2, 0.1, 0.5, -0.008], [1.0, 2.0]), want, rtol=1e-15,
                 what="paper_numerical step (cube)")


@pytest.mark.parametrize("root", ["cbrt", "cube"])
def test_paper_numerical_matches_numpy(root):
    rng = np.random.default_rng(5)
    F = paper_numerical(0.1, root=root).step_function()
    for _ in range(50):
        x, u = rng.uniform(-2, 2, 4), rng.uniform(-3, 3, 2)
        want = npref.plant_step("paper_numerical", {"root": root}, 0.1, (2, 2), x, u)
        assert_close(np.array(F(x, u)).ravel(), want, what=f"paper_numerical ({root})")


def test_paper_numerical_cbrt_is_the_real_cube_root():
    # cbrt of a negative number is real and negative: y2k1 = -27 contributes -3.
    P = paper_numerical(0.1)
    y = np.array(P.f([0.0, 0.0, 0.0, -27.0], [0.0, 0.0])).ravel()
    assert_close(y, [0.0, -3.0], rtol=1e-14, atol=1e-15, what="f at y2k1 = -27")


def test_paper_numerical_is_in_the_class():
    # Sec. 1: f_i depends on u_i only -- df1/du2 = df2/du1 = 0 everywhere.
    P = paper_numerical(0.1)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    J = ca.Function("J", [x, u], [ca.jacobian(P.f(x, u), u)])
    rng = np.random.default_rng(6)
    for _ in range(10):
        Jv = np.array(J(rng.normal(size=4), rng.normal(size=2)))
        assert Jv[0, 1] == 0.0 and Jv[1, 0] == 0.0
        assert Jv[0, 0] > 0 and Jv[1, 1] == pytest.approx(1.3, rel=1e-15)


# ---------------------------------------------------------------------------
# two_link_arm (22), (23)
# ---------------------------------------------------------------------------

def test_arm_paper_discretization_hand_values():
    # (23) with p = (2.91, 0.12, 0.18), Ts = 0.01, T = (1, 0.5).
    # Point A: x = [q1k, q1k1, q2k, q2k1] = [0, 0.01, 0, 0]. sin(q2k) = 0 -> C = 0;
    #   cos(q2k) = 1 -> M = [[2.91 + 0.36, 0.12 + 0.18], [0.30, 0.12]] = [[3.27, 0.3], [0.3, 0.12]]
    #   det M = 3.27 * 0.12 - 0.09 = 0.3024
    #   M^-1 T = [(0.12 * 1 - 0.3 * 0.5), (-0.3 * 1 + 3.27 * 0.5)] / 0.3024
    #          = [-0.03, 1.335] / 0.3024 = [-0.0992063492063492, 4.4146825396825395]
    #   q_{k+2} = q_{k+1} + Ts M^-1 T = [0.01 - 0.000992063492063492, 0.044146825396825395]
    #           = [0.009007936507936508, 0.0441468253968254]
    # Point B: x = [0, 0.01, pi/2, pi/2 + 0.02]: dq = (0.01, 0.02), sin = 1, cos = 0:
    #   C = p3 [-2 dq1 dq2 - dq2^2, dq1^2] / Ts^2 = 0.18 [-0.0004 - 0.0004, 0.0001] / 1e-4
    #     = 0.18 [-8, 1] = [-1.44, 0.18];  T - C = [2.44, 0.32]
    #   M = [[2.91, 0.12], [0.12, 0.12]], det = 0.3492 - 0.0144 = 0.3348
    #   M^-1 (T - C) = [0.12 * 2.44 - 0.12 * 0.32, -0.12 * 2.44 + 2.91 * 0.32] / 0.3348
    #                = [0.2544, 0.6384] / 0.3348 = [0.7598566308243728, 1.906810035842294]
    #   q_{k+2} = [0.01 + 0.007598566308243728, pi/2 + 0.02 + 0.01906810035842294]
    P = two_link_arm(0.01)
    assert_close(_step(P, [0.0, 0.01, 0.0, 0.0], [1.0, 0.5]),
                 [0.01, 0.009007936507936508, 0.0, 0.0441468253968254], rtol=1e-14,
                 what="arm (23), point A")
    h = math.pi / 2
    assert_close(_step(P, [0.0, 0.01, h, h + 0.02], [1.0, 0.5]),
                 [0.01, 0.01759856630824373, h + 0.02, h + 0.03906810035842294], rtol=1e-14,
                 what="arm (23), point B")


def test_arm_euler_discretization_hand_values():
    # Consistent Euler (equations.md section 9): q_{k+2} = 2 q_{k+1} - q_k + Ts^2 M^-1 (T - C).
    # Point A above: M^-1 T = [-0.0992063492063492, 4.4146825396825395], Ts^2 = 1e-4:
    #   q_{k+2} = [0.02 - 0 - 9.92063492063492e-6, 0 + 4.4146825396825395e-4]
    #           = [0.019990079365079367, 0.00044146825396825396]
    P = two_link_arm(0.01, discretization="euler")
    assert_close(_step(P, [0.0, 0.01, 0.0, 0.0], [1.0, 0.5]),
                 [0.01, 0.019990079365079367, 0.0, 0.00044146825396825396], rtol=1e-14,
                 what="arm euler, point A")


def _random_arm_point(rng):
    x = rng.uniform(-1.5, 1.5, 4)
    x[1] = x[0] + rng.uniform(-0.03, 0.03)
    x[3] = x[2] + rng.uniform(-0.03, 0.03)
    return x, rng.uniform(-3, 3, 2)


@pytest.mark.parametrize("disc", ["paper", "euler", "rk4"])
def test_arm_matches_numpy(disc):
    rng = np.random.default_rng(7)
    opts = {"discretization": disc, "p1": 2.5, "p2": 0.2, "p3": 0.1}
    for Ts, nsub in ((0.01, 1), (0.05, 3)):
        o = dict(opts, rk4_substeps=nsub) if disc == "rk4" else opts
        F = two_link_arm(Ts, **o).step_function()
        for _ in range(30):
            x, T = _random_arm_point(rng)
            want = npref.plant_step("two_link_arm", o, Ts, (2, 2), x, T)
            assert_close(np.array(F(x, T)).ravel(), want, what=f"arm {disc}, Ts={Ts}")


def _fine_integration(x, T, Ts):
    """q(Ts) of (22) from q_{k+1} with velocity (q_{k+1} - q_k)/Ts, torque held (DOP853)."""
    q = np.array([x[1], x[3]])
    v = (q - np.array([x[0], x[2]])) / Ts
    sol = solve_ivp(lambda t, s: np.concatenate([s[2:], npref.arm_accel(s[:2], s[2:], T)]),
                    (0.0, Ts), np.concatenate([q, v]), method="DOP853", rtol=1e-13, atol=1e-15)
    assert sol.success
    return sol.y[:2, -1]


def test_arm_rk4_against_fine_integration():
    # RK4 of (22) over one period must agree with an accurate integration of the ODE; the
    # error must fall like h^4 (ratio ~16 when the RK4 substeps double).
    rng = np.random.default_rng(8)
    Ts = 0.01
    F1 = two_link_arm(Ts, discretization="rk4").step_function()
    F2 = two_link_arm(Ts, discretization="rk4", rk4_substeps=2).step_function()
    F8 = two_link_arm(Ts, discretization="rk4", rk4_substeps=8).step_function()
    for _ in range(6):
        x, T = _random_arm_point(rng)
        exact = _fine_integration(x, T, Ts)
        e1 = np.max(np.abs(np.array(F1(x, T)).ravel()[[1, 3]] - exact))
        e2 = np.max(np.abs(np.array(F2(x, T)).ravel()[[1, 3]] - exact))
        e8 = np.max(np.abs(np.array(F8(x, T)).ravel()[[1, 3]] - exact))
        assert e1 < 1e-9, f"RK4 (1 substep) off the ODE solution by {e1:.3e} at x={x}"
        assert e8 < 1e-12, f"RK4 (8 substeps) off the ODE solution by {e8:.3e} at x={x}"
        if e1 > 1e-12:
            assert 10 < e1 / e2 < 25, f"RK4 error ratio {e1 / e2:.2f} is not ~16 (order 4)"


def test_arm_discretizations_differ_as_documented():
    # From rest (q_{k+1} = q_k) with C = 0: paper (23) moves by Ts acc, Euler by Ts^2 acc and
    # the exact solution (RK4) by Ts^2 acc / 2 to leading order -- (23) is not consistent.
    x, T, Ts = [0.1, 0.1, 0.2, 0.2], [1.0, -0.5], 0.01
    acc = npref.arm_accel([0.1, 0.2], [0.0, 0.0], T)
    dq = {d: _step(two_link_arm(Ts, discretization=d), x, T)[[1, 3]] - [0.1, 0.2]
          for d in ("paper", "euler", "rk4")}
    assert_close(dq["paper"], Ts * acc, rtol=1e-12, what="paper displacement")
    assert_close(dq["euler"], Ts ** 2 * acc, rtol=1e-12, what="euler displacement")
    assert_close(dq["rk4"], Ts ** 2 * acc / 2, rtol=2e-2, what="rk4 displacement")


def test_arm_is_outside_the_class():
    # Sec. 9: f_1 depends on both torques (M^-1 couples them).
    P = two_link_arm(0.01)
    x = [0.1, 0.1, 0.3, 0.3]
    a = np.array(P.f(x, [0.0, 0.0])).ravel()
    b = np.array(P.f(x, [0.0, 1.0])).ravel()
    assert a[0] != b[0]


# ---------------------------------------------------------------------------
# chain
# ---------------------------------------------------------------------------

def test_chain_hand_values():
    # chain(subsystems=2, order=2, coupling=0.2) (docstring of fsmc_sym.blocks.plant.chain):
    #   y_{i,k+2} = 0.5 tanh(y_{i,k+1}) + 0.2 sin(y_{i-1,k}) + (1 + 0.25/(1 + y_{i,k}^2)) u_i
    #               + 0.05 cos(y_{i,k}),   y_{0,k} = y_{2,k}
    # x = [y1k, y1k1, y2k, y2k1] = [0, 0.5, 1, -0.5], u = [1, 2]:
    #   y1: 0.5 tanh(0.5) + 0.2 sin(1) + 1.25 * 1 + 0.05 cos(0)
    #     = 0.23105857863000487 + 0.16829419696157932 + 1.25 + 0.05 = 1.6993527755915843
    #   y2: 0.5 tanh(-0.5) + 0.2 sin(0) + (1 + 0.25/2) * 2 + 0.05 cos(1)
    #     = -0.23105857863000487 + 2.25 + 0.02701511529340699 = 2.045956536663402
    P = chain(0.1)
    assert_close(_step(P, [0.0, 0.5, 1.0, -0.5], [1.0, 2.0]),
                 [0.5, 1.6993527755915843, -0.5, 2.045956536663402], rtol=1e-15,
                 what="chain step")


@pytest.mark.parametrize("opts", [{}, {"subsystems": 3, "order": 2, "coupling": 0.5},
                                  {"subsystems": 2, "order": 1, "coupling": -0.3},
                                  {"subsystems": 1, "order": 3}])
def test_chain_matches_numpy(opts):
    rng = np.random.default_rng(9)
    P = chain(0.1, **opts)
    F = P.step_function()
    full = {"subsystems": 2, "order": 2, "coupling": 0.2, **opts}
    assert P.r == (full["order"],) * full["subsystems"]
    for _ in range(30):
        x, u = rng.uniform(-2, 2, P.n), rng.uniform(-2, 2, P.m)
        want = npref.plant_step("chain", full, 0.1, P.r, x, u)
        assert_close(np.array(F(x, u)).ravel(), want, what=f"chain {opts}")


# ---------------------------------------------------------------------------
# Plant object and options
# ---------------------------------------------------------------------------

def test_step_function_shifts_each_block():
    # Section 1 layout: x_{k+1} = [y_{1,k+1}, ..., y_{1,k+r1}, y_{2,k+1}, ...]; r = (3, 1).
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    from fsmc_sym import Plant

    P = Plant.from_expressions("toy", (3, 1), x, u, ca.vertcat(10 + u[0], 20 + u[1]))
    assert P.offsets == (0, 3) and P.n == 4 and P.m == 2
    assert_close(_step(P, [1.0, 2.0, 3.0, 4.0], [0.5, 0.25]), [2.0, 3.0, 10.5, 20.25],
                 rtol=0, atol=0, what="shifted state")


@pytest.mark.parametrize(("name", "options", "message"), [
    ("paper_numerical", {"root": "sqrt"}, "option root must be one of 'cbrt', 'cube'"),
    ("paper_numerical", {"gain": 1.0}, "has no option 'gain'; allowed: root"),
    ("two_link_arm", {"discretization": "midpoint"}, "option discretization must be one of"),
    ("two_link_arm", {"p1": -1.0}, "option p1 must be a finite number > 0"),
    ("two_link_arm", {"p3": "0.18"}, "option p3 must be a finite number > 0"),
    ("two_link_arm", {"rk4_substeps": 0}, "option rk4_substeps must be an integer >= 1"),
    ("two_link_arm", {"rk4_substeps": True}, "option rk4_substeps must be an integer >= 1"),
    ("chain", {"order": 0}, "option order must be an integer >= 1"),
    ("chain", {"subsystems": 2.0}, "option subsystems must be an integer >= 1"),
    ("nonexistent", {}, "unknown built-in plant 'nonexistent'"),
])
def test_bad_plant_options_rejected(name, options, message):
    with pytest.raises(PlantError, match=message):
        make_plant(name=name, Ts=0.01, options=options)


@pytest.mark.parametrize("coupling", ["0.5", "1+1", True, math.nan, math.inf, [0.1]])
def test_chain_coupling_must_be_a_finite_number(coupling):
    # Strings are never evaluated nor converted, bools are not numbers, and a non-finite
    # coupling makes every trajectory NaN: each must be a PlantError naming the option
    # (like the arm's p1..p3), not a silent float() conversion or a bare ValueError.
    with pytest.raises(PlantError, match="option coupling"):
        chain(0.1, coupling=coupling)
