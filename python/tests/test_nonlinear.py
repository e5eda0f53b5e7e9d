"""A nonlinear plant from Python callables: its cost against the LTI path, its gradient
against central differences, designs, DDP, and bad callables."""

import numpy as np
import pytest

import trajbench
from conftest import ROOT

PENDULUM = str(ROOT / "problems" / "pendulum.toml")
TWO_MASSES = str(ROOT / "problems" / "two-masses.toml")


def pendulum(g_over_l=9.81, damping=0.5, inertia=1.0):
    """The inverted pendulum of problems/pendulum.toml (theta from the top)."""

    def f(x, u):
        return [x[1], g_over_l * np.sin(x[0]) - damping * x[1] + u[0] / inertia]

    def jacobians(x, u):
        return [[0.0, 1.0], [g_over_l * np.cos(x[0]), -damping]], [[0.0], [1.0 / inertia]]

    return f, jacobians


def test_a_linear_field_through_rk4_is_the_lti_problem():
    p = trajbench.Problem.load(TWO_MASSES)
    a = np.loadtxt(ROOT / "problems" / "two-masses" / "A.csv", delimiter=",")
    b = np.loadtxt(ROOT / "problems" / "two-masses" / "B.csv", delimiter=",").reshape(4, 1)
    nl = p.nonlinear(lambda x, u: a @ x + b @ u, lambda x, u: (a, b))
    K = np.array([[0.8, -0.3]])
    J, per_start = nl.evaluate(K)
    ref = p.evaluate(K)
    # RK4 against the zero-order hold's exponential: fourth order in h = 0.01.
    assert abs(J - ref.J) <= 1e-8 * ref.J
    assert len(per_start) == 4
    g = nl.gradient(K)
    assert np.allclose(g, p.gradient(K), rtol=1e-7, atol=1e-10 * np.abs(g).max())


def test_the_gradient_through_a_python_plant_matches_central_differences():
    p = trajbench.Problem.load(PENDULUM)
    nl = p.nonlinear(*pendulum())
    K = p.lqr_gain()
    J, g = nl.cost_and_gradient(K)
    assert J == nl.evaluate(K)[0]
    fd = np.zeros_like(K)
    for j in range(K.shape[1]):
        d = 1e-5 * max(1.0, abs(K[0, j]))
        up, down = K.copy(), K.copy()
        up[0, j] += d
        down[0, j] -= d
        fd[0, j] = (nl.evaluate(up)[0] - nl.evaluate(down)[0]) / (2 * d)
    assert np.abs(g - fd).max() <= 1e-6 * np.abs(fd).max()


def test_a_design_on_the_pendulum_beats_the_lqr_gain_and_ddp_beats_the_design_on_its_start():
    p = trajbench.Problem.load(PENDULUM)
    nl = p.nonlinear(*pendulum())
    lqr = p.lqr_gain()
    d = nl.synthesize(method="bfgs", init="lqr", tol=1e-12)
    assert d.termination in ("cost_change", "gradient_norm")
    assert d.J < 0.99 * nl.evaluate(lqr)[0]
    assert d.K.shape == (1, 2)
    states, inputs = nl.simulate(d.K, start=2)
    assert states.shape == (p.steps + 1, 2) and inputs.shape == (p.steps + 1, 1)
    assert abs(states[-1, 0]) < 1e-3  # stabilised at the top
    r = nl.ddp(start=2)
    assert r["termination"] == "expected_decrease"
    assert r["J"] < nl.evaluate(d.K, start=2)[0]
    assert r["gains"].shape == (p.steps + 1, 1, 2)
    assert r["states"][0, 0] == p.starts[2, 0]


def test_wrong_jacobians_a_wrong_shape_and_an_exception_are_reported(tmp_path):
    p = trajbench.Problem.load(PENDULUM)
    f, jac = pendulum()
    with pytest.raises(trajbench.Error, match="jacobians: expected the Jacobians of f"):
        p.nonlinear(f, lambda x, u: ([[0.0, 1.0], [9.81, -0.5]], [[0.0], [2.0]]))
    with pytest.raises(trajbench.Error, match=r"f: expected f\(x, u\) to return 2 numbers, found 3"):
        p.nonlinear(lambda x, u: [0.0, 0.0, 0.0], jac)
    calls = {"n": 0}

    def flaky(x, u):
        calls["n"] += 1
        if calls["n"] > 500:
            raise ZeroDivisionError("the user's plant failed")
        return f(x, u)

    nl = p.nonlinear(flaky, jac)
    with pytest.raises(ZeroDivisionError, match="the user's plant failed"):
        nl.evaluate(p.lqr_gain())
    with pytest.raises(trajbench.Error, match=r"f: expected f\(x, u\) to return 4 numbers, found 2"):
        trajbench.Problem.load(TWO_MASSES).nonlinear(f, jac)
    infinite = tmp_path / "pendulum-infinite.toml"
    infinite.write_text(open(PENDULUM).read().replace("horizon = 5.0", 'horizon = "infinite"'))
    with pytest.raises(trajbench.Error, match="time.horizon: the nonlinear feedback objective needs a finite horizon"):
        trajbench.Problem.load(str(infinite)).nonlinear(f, jac)


def test_a_masked_gain_on_the_pendulum_keeps_its_fixed_entry_at_zero():
    base = trajbench.Problem.load(PENDULUM)
    A = [[0.0, 1.0], [9.81, -0.5]]
    B = [[0.0], [1.0]]
    p = trajbench.Problem.lti(A, B, Q=np.diag([10.0, 1.0]), R=0.5, starts=base.starts, horizon=5.0, step=0.01, mask=[[1, 0]])
    assert p.structure == "mask"
    nl = p.nonlinear(*pendulum())
    # Proportional on the angle alone (stabilising above K = g/l, thanks to the damping):
    # the design keeps the velocity entry at 0 and does worse than the full gain.
    d = nl.synthesize(method="bfgs", init=[[20.0, 0.0]], tol=1e-12)
    assert d.K[0, 1] == 0.0 and d.K[0, 0] != 20.0
    g = nl.gradient(d.K)
    assert g.shape == (1, 2) and abs(g[0, 0]) < 1e-4 * abs(g[0, 1])
    full = base.nonlinear(*pendulum()).synthesize(method="bfgs", init="lqr", tol=1e-12)
    assert full.J < d.J
    # From the zero gain (the upright pendulum falls): a few iterations still lower J.
    z = base.nonlinear(*pendulum()).synthesize(method="bfgs", init="zero", max_iter=3)
    assert z.iterations == 3 and z.J < base.nonlinear(*pendulum()).evaluate(0)[0]
    with pytest.raises(trajbench.Error, match="init: expected lqr, zero or an array"):
        nl.synthesize(init="relaxation")
