"""A nonlinear plant from Python callables: its cost against the LTI path, its gradient
and Hessian-vector products against central differences, designs, certificates, DDP,
and bad callables."""

import numpy as np
import pytest

import trajbench
from conftest import ROOT, interrupt_after

PENDULUM = str(ROOT / "problems" / "pendulum.toml")
TWO_MASSES = str(ROOT / "problems" / "two-masses.toml")


def pendulum(g_over_l=9.81, damping=0.5, inertia=1.0):
    """The inverted pendulum of problems/pendulum.toml (theta from the top)."""

    def f(x, u):
        return [x[1], g_over_l * np.sin(x[0]) - damping * x[1] + u[0] / inertia]

    def jacobians(x, u):
        return [[0.0, 1.0], [g_over_l * np.cos(x[0]), -damping]], [[0.0], [1.0 / inertia]]

    return f, jacobians


def pendulum_hessian(g_over_l=9.81):
    """The pendulum's second derivatives: only d2 f_2 / dtheta2 = -(g/l) sin(theta)."""

    def hessian(x, u, w, dx, du):
        return [-w[1] * g_over_l * np.sin(x[0]) * dx[0], 0.0], [0.0]

    return hessian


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
    # Transcription on the (unstable) plant reaches DDP's optimum.
    t = nl.transcription(start=2)
    assert t["termination"] == "cost_change" and abs(t["J"] - r["J"]) <= 1e-8 * r["J"]
    assert t["max_dynamics_violation"] <= 1e-9 and t["states"].shape == (p.steps + 1, 2)
    assert r["gains"].shape == (p.steps + 1, 1, 2)
    assert r["states"][0, 0] == p.starts[2, 0]
    # Single shooting in the Riccati coordinates of the file's linearisation, closed
    # around the Python plant, reaches it too; in the inputs, newton-tr needs hessian=.
    s = nl.shooting(start=2, coordinates="riccati")
    # (the stationary rule, the command's default: it ends on the gradient or on no progress)
    assert s["termination"] in ("relative_gradient", "no_progress") and abs(s["J"] - r["J"]) <= 1e-8 * r["J"], (s["J"], r["J"])
    assert s["inputs"].shape == (p.steps + 1, 1)
    # The one-step rule is there when asked for, and says so.
    assert nl.shooting(start=2, coordinates="riccati", rule="rel", tol=1e-10)["termination"] == "cost_change"
    with pytest.raises(trajbench.Error, match="rule"):
        nl.shooting(rule="sometimes")
    with pytest.raises(trajbench.Error, match="coordinates"):
        nl.shooting(coordinates="riccati", solver="newton-tr")
    with pytest.raises(trajbench.Error, match="coordinates"):
        nl.shooting(coordinates="polar")


def test_wrong_jacobians_a_wrong_shape_and_an_exception_are_reported(tmp_path):
    p = trajbench.Problem.load(PENDULUM)
    f, jac = pendulum()
    with pytest.raises(trajbench.Error, match="jacobians: expected the Jacobians of f"):
        p.nonlinear(f, lambda x, u: ([[0.0, 1.0], [9.81, -0.5]], [[0.0], [2.0]]))
    # A NaN entry is no Jacobian either (the check's maximum keeps it).
    with pytest.raises(trajbench.Error, match="jacobians: expected the Jacobians of f.*NaN"):
        p.nonlinear(f, lambda x, u: ([[0.0, 1.0], [float("nan"), -0.5]], [[0.0], [1.0]]))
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


def test_with_second_derivatives_newton_tr_designs_and_certify_certifies_on_the_plant():
    p = trajbench.Problem.load(PENDULUM)
    nl = p.nonlinear(*pendulum(), hessian=pendulum_hessian())
    K, V = p.lqr_gain(), np.array([[1.5, -0.4]])
    # H V against central differences of the exact gradient.
    hv = nl.hessian_product(K, V)
    t = 1e-6 * np.abs(K).max()
    fd = (nl.gradient(K + t * V) - nl.gradient(K - t * V)) / (2 * t)
    assert np.abs(hv - fd).max() <= 1e-6 * np.abs(hv).max()
    gn = nl.hessian_product(K, V, gauss_newton=True)
    assert np.abs(gn - hv).max() > 1e-3 * np.abs(hv).max()
    # (Its iterations against bfgs's: tests/nonlinear.rs, with the plant in Rust.)
    d = nl.synthesize(method="newton-tr", init="lqr", tol=1e-300, gradient_tol=1e-10)
    assert d.termination == "gradient_norm" and d.iterations <= 10
    c = nl.certify(d.K, first_gradient=float(d.log["gradient_norm"][0]), gradient_tol=1e-8)
    assert c["verdict"] == "local minimum" and c["lambda_min"] > 0 and c["flat"] == 0
    assert nl.certify(K, gradient_tol=1e-8)["verdict"] == "not stationary"
    # DDP proper: the same optimum as iLQR, other gains.
    exact, ilqr = nl.ddp(start=2, tol=1e-13, hessian="exact"), nl.ddp(start=2, tol=1e-13)
    assert abs(exact["J"] - ilqr["J"]) <= 1e-10 * ilqr["J"]
    assert abs(exact["gains"][0, 0, 0] - ilqr["gains"][0, 0, 0]) > 0.1 * abs(exact["gains"][0, 0, 0])
    with pytest.raises(trajbench.Error, match="hessian: expected `gauss-newton` or `exact`"):
        nl.ddp(hessian="newton")


def test_without_or_with_wrong_second_derivatives_the_exact_methods_are_refused():
    p = trajbench.Problem.load(PENDULUM)
    plain = p.nonlinear(*pendulum())
    K = p.lqr_gain()
    with pytest.raises(trajbench.Error, match="second_order"):
        plain.certify(K)
    with pytest.raises(trajbench.Error, match="second_order"):
        plain.hessian_product(K, K)
    with pytest.raises(trajbench.Error, match="second_order"):
        plain.synthesize(method="newton-tr")
    with pytest.raises(trajbench.Error, match="curvature: exact DDP needs the plant's second derivatives"):
        plain.ddp(hessian="exact")
    with pytest.raises(trajbench.Error, match="hessian: expected the second derivatives of f"):
        p.nonlinear(*pendulum(), hessian=lambda x, u, w, dx, du: ([0.0, 0.0], [0.0]))
    with pytest.raises(trajbench.Error, match=r"hessian: expected hessian\(x, u, w, dx, du\) to return \(hx, hu\) of 2 and 1 numbers, found 3 and 1"):
        p.nonlinear(*pendulum(), hessian=lambda x, u, w, dx, du: ([0.0, 0.0, 0.0], [0.0]))


@pytest.mark.parametrize("plant", ["callables", "formulas"])
def test_ctrl_c_stops_a_design_on_a_nonlinear_plant_keeping_it(ctrl_c, plant):
    # The callables' f runs on the design's own thread; Python's thread sees the signal.
    if plant == "callables":
        nl = trajbench.Problem.load(PENDULUM).nonlinear(*pendulum())
    else:
        nl = trajbench.Problem.load(ROOT / "problems" / "pendulum-nonlinear.toml").nonlinear()
    K0 = nl.problem.lqr_gain()
    # The formulas' design ends by itself (cost_change at round-off, 236 iterations) after
    # 0.5-0.65 s on a 2-core machine, about 2 ms an iteration: the signal comes well before.
    timer = interrupt_after(0.1)
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            nl.synthesize(method="sd", init=K0, tol=1e-300, max_iter=10**7)
    finally:
        timer.cancel()
    d = info.value.design
    assert isinstance(d, trajbench.NonlinearDesign) and d.termination == "interrupted"
    assert 0 < d.iterations < 10**7
    assert d.J == pytest.approx(nl.evaluate(d.K)[0], rel=1e-12) and d.J <= nl.evaluate(K0)[0]
