"""Problem.evaluate / gradient / simulate against the command line, to the bit."""

import math
from pathlib import Path

import numpy as np
import pytest

import trajbench
from conftest import ROOT, cli_json, write_gain

# Every bundled problem file, the [dynamics] ones (evaluated through their formulas) too.
PAPER = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "problems").glob("*.toml"))
COMPLEIB = ["problems/compleib/AC2.toml", "problems/compleib/HE1.toml", "problems/compleib/DIS1.toml", "problems/compleib/NN5.toml"]


def close(a, b, tol=1e-12):
    """a (ours) equals b (the CLI's JSON, where null is a non-finite number) to tol."""
    if b is None:
        return a is None or not math.isfinite(a)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= tol * max(1.0, abs(b))


def random_gain(p, seed, scale=0.05):
    return scale * np.random.default_rng(seed).standard_normal(p.gain_shape) * (p.mask if p.mask is not None else 1)


@pytest.mark.parametrize("path", PAPER + COMPLEIB)
def test_evaluate_matches_eval(path, tmp_path):
    p = trajbench.Problem.load(ROOT / path)
    for k, gain_args in [(p.initial_gain(), []), (random_gain(p, 1), None)]:
        if gain_args is None:
            gain_args = ["--gain", write_gain(tmp_path / "k.csv", k)]
        ref = cli_json("eval", path, "--infinite", *gain_args) if _continuous_lq(p) else cli_json("eval", path, *gain_args)
        e = p.evaluate(k, infinite=_continuous_lq(p))
        assert close(e.J, ref["J"]), (path, e.J, ref["J"])
        for name, v in e.parts.items():
            assert close(v, ref[name]), (path, name)
        if "starts" in ref:
            assert len(e.starts) == len(ref["starts"])
            for s, r in zip(e.starts, ref["starts"]):
                assert s.index == r["index"] and close(s.J, r["J"])
                assert s.diverged_at == r["diverged_at_step"]
            assert e.diverged == ref["diverged"]
        if "J_inf" in ref:
            assert close(e.J_inf, ref["J_inf"]) and e.unstable == ref["unstable"]
        assert (e.J_linearised is None) == ("J_linearised" not in ref), path
        if "J_linearised" in ref:
            assert close(e.J_linearised, ref["J_linearised"]), path


def _continuous_lq(p):
    # The COMPleib problems (and two-masses) are continuous LQ plants: J_inf is defined.
    return p.infinite or p.name.startswith(("AC", "HE", "DIS", "NN", "two"))


def test_acceptance_line():
    # python -c "import trajbench; print(trajbench.Problem.load('problems/paper-openloop.toml').evaluate(0).J)"
    ref = cli_json("eval", "problems/paper-openloop.toml")["J"]
    j = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml").evaluate(0).J
    assert j == ref and abs(j - 428.4) < 1e-9


def test_infinite_horizon_problem_matches_eval(tmp_path):
    p = trajbench.Problem.load(ROOT / "problems/compleib/AC2.toml")
    text = (ROOT / "problems/compleib/AC2.toml").read_text()
    # The same system with horizon = "infinite", beside the original (its CSV files).
    inf = ROOT / "problems/compleib/AC1-infinite-test.toml"
    import re

    inf.write_text(re.sub(r"horizon\s*=\s*[0-9.]+", 'horizon = "infinite"', text))
    try:
        q = trajbench.Problem.load(inf)
        assert q.infinite and q.horizon == math.inf
        k = trajbench.Problem.load(ROOT / "problems/compleib/AC2.toml").synthesize(max_iter=200).K
        ref = cli_json("eval", inf.relative_to(ROOT), "--gain", write_gain(tmp_path / "k.csv", k))
        e = q.evaluate(k)
        assert close(e.J, ref["J"]) and close(e.J_inf, ref["J_inf"])
        assert [s.J_inf for s in e.starts] == pytest.approx([s["J_inf"] for s in ref["starts_inf"]], rel=1e-12)
        j, g = q.cost_and_gradient(k)
        assert close(j, ref["J"])
        _check_fd(lambda kk: q.evaluate(kk).J, k, g)
    finally:
        inf.unlink()
    assert p.evaluate(0, infinite=True).J_inf is not None


def _check_fd(f, k, g, h=1e-6, tol=1e-6):
    """g against central differences of f, entry by entry (relative to |g|_inf)."""
    fd = np.zeros_like(k)
    for idx in np.ndindex(*k.shape):
        kp, km = k.copy(), k.copy()
        kp[idx] += h
        km[idx] -= h
        fd[idx] = (f(kp) - f(km)) / (2 * h)
    scale = max(np.abs(fd).max(), 1e-300)
    assert np.abs(fd - g).max() <= tol * scale, (fd, g)


@pytest.mark.parametrize(
    "path", ["problems/two-masses.toml", "problems/compleib/HE1.toml", "problems/paper-fig1.toml", "problems/cart-pole.toml"]
)
def test_gradient_is_dJ_dK_in_nu_by_ny_order(path):
    p = trajbench.Problem.load(ROOT / path)
    k = random_gain(p, 2)
    g = p.gradient(k)
    assert g.shape == p.gain_shape and g.dtype == np.float64
    if p.nu * p.ny > 60:  # a sample of entries keeps the test quick
        rng = np.random.default_rng(3)
        for _ in range(12):
            i, j = rng.integers(p.nu), rng.integers(p.ny)
            kp, km = k.copy(), k.copy()
            h = 1e-6
            kp[i, j] += h
            km[i, j] -= h
            fd = (p.evaluate(kp).J - p.evaluate(km).J) / (2 * h)
            assert abs(fd - g[i, j]) <= 1e-6 * np.abs(g).max()
    else:
        _check_fd(lambda kk: p.evaluate(kk).J, k, g)


def test_simulate_shapes_and_law():
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    k = random_gain(p, 4)
    x, u = p.simulate(k, start=0)
    assert x.shape == (p.steps + 1, p.nx) and u.shape == (p.steps + 1, p.nu)
    assert x.dtype == np.float64 and x.flags.c_contiguous
    np.testing.assert_array_equal(x[0], p.starts[0])
    assert p.times().shape == (p.steps + 1,)


def test_simulate_follows_the_output_feedback_law():
    # u = u_e - K (C x - C x_e), on a plant whose equilibrium is not the origin.
    a = np.array([[0.0, 1.0, 0.0], [-2.0, -0.3, 1.0], [0.0, 0.0, -1.0]])
    b = np.array([[0.0], [1.0], [0.5]])
    c = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    u_e = np.array([2.0])
    x_e = np.linalg.solve(a, -b @ u_e)
    p = trajbench.Problem.lti(a, b, c, Q=1, R=0.1, starts=[x_e + [1.0, 0.0, 0.5]], x_e=x_e, u_e=u_e, horizon=5)
    k = np.array([[0.7, -0.2]])
    x, u = p.simulate(k)
    np.testing.assert_allclose(u, u_e - (x - x_e) @ c.T @ k.T, rtol=0, atol=1e-12)
    # and the states follow the sampled plant: x_k -> x_e
    assert np.linalg.norm(x[-1] - x_e) < np.linalg.norm(x[0] - x_e)


@pytest.mark.parametrize(
    "make",
    [
        lambda k: np.asfortranarray(k),
        lambda k: np.ascontiguousarray(k),
        lambda k: np.repeat(np.repeat(k, 2, axis=0), 3, axis=1)[::2, ::3],  # strided view
        lambda k: k.T.copy().T,  # Fortran order through a transpose
        lambda k: k.tolist(),
    ],
)
def test_any_array_layout_gives_the_same_cost(make):
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    k = random_gain(p, 6)
    assert p.evaluate(make(k)).J == p.evaluate(k).J
    np.testing.assert_array_equal(p.gradient(make(k)), p.gradient(k))


def test_integer_arrays_are_accepted():
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    k = np.zeros(p.gain_shape, dtype=np.int64)
    assert p.evaluate(k).J == p.evaluate(0).J


@pytest.mark.parametrize(
    "path, infinite", [("problems/two-masses.toml", False), ("problems/compleib/HE1.toml", True), ("problems/cart-pole.toml", False)]
)
def test_hessian_product_is_the_derivative_of_the_gradient(path, infinite, tmp_path):
    """H V against central differences of the gradient along V (J_h, J_inf of an
    infinite-horizon copy of HE1, and J_h through the cart-pole's formulas); the
    Gauss-Newton model is symmetric and not below 0."""
    import re

    if infinite:
        text = re.sub(r"horizon\s*=\s*[0-9.]+", 'horizon = "infinite"', (ROOT / path).read_text())
        (tmp_path / "p.toml").write_text(text)
        p = trajbench.Problem.load(tmp_path / "p.toml")
        assert p.infinite
    else:
        p = trajbench.Problem.load(ROOT / path)
    k, v, u = (random_gain(p, s) for s in (4, 5, 6))
    if infinite:
        # HE1 is open-loop unstable: near its J_inf design the loop is Hurwitz.
        k = p.synthesize(max_iter=100).K + 0.2 * k
        with pytest.raises(trajbench.Error, match="not Hurwitz"):
            p.hessian_product(np.zeros(p.gain_shape), v)
    hv = p.hessian_product(k, v)
    assert hv.shape == p.gain_shape and hv.dtype == np.float64
    errors = []
    for t in (1e-4, 1e-5, 1e-6):
        fd = (p.gradient(k + t * v) - p.gradient(k - t * v)) / (2 * t)
        errors.append(np.abs(fd - hv).max() / np.abs(hv).max())
    assert min(errors) < 1e-6, errors
    gv, gu = p.hessian_product(k, v, gauss_newton=True), p.hessian_product(k, u, gauss_newton=True)
    assert np.sum(u * gv) == pytest.approx(np.sum(v * gu), rel=1e-10)
    assert np.sum(v * gv) >= 0.0
    assert not np.allclose(gv, hv, rtol=1e-6)
