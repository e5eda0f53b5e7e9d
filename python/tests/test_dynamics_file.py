"""A nonlinear plant written in a problem file ([dynamics]): Problem.nonlinear() without
callables is the file's plant, the same as the hand-written pendulum; the problem's own
methods run through it, and what is for linear plants (J_inf) refuses it, naming
dynamics."""

import numpy as np
import pytest

import trajbench
from conftest import ROOT, cli_json, write_gain
from test_nonlinear import pendulum, pendulum_hessian

FILE = str(ROOT / "problems" / "pendulum-nonlinear.toml")
PENDULUM = str(ROOT / "problems" / "pendulum.toml")


def test_the_file_plant_is_the_python_pendulum():
    own = trajbench.Problem.load(FILE).nonlinear()
    theirs = trajbench.Problem.load(PENDULUM).nonlinear(*pendulum(), hessian=pendulum_hessian())
    for K in (np.array([[20.0, 6.0]]), np.array([[3.0, 0.4]]), 0):
        J, per_start = own.evaluate(K)
        J_ref, per_start_ref = theirs.evaluate(K)
        assert abs(J - J_ref) <= 1e-12 * J_ref
        assert np.allclose(per_start, per_start_ref, rtol=1e-12, atol=0)
    K = np.array([[20.0, 6.0]])
    V = np.array([[1.0, -0.5]])
    assert np.allclose(own.hessian_product(K, V), theirs.hessian_product(K, V), rtol=1e-10, atol=0)


def test_newton_tr_on_the_file_plant_ends_at_a_certified_minimum():
    nl = trajbench.Problem.load(FILE).nonlinear()
    d = nl.synthesize("newton-tr", tol=1e-12, gradient_tol=1e-9)
    assert abs(d.J - 27.152142540604) <= 1e-9 * d.J
    first = float(np.asarray(d.log["gradient_norm"])[0])
    c = nl.certify(d.K, first_gradient=first)
    assert c["verdict"] == "local minimum"


def test_the_commands_methods_run_through_the_file_plant():
    p = trajbench.Problem.load(FILE)
    d = p.synthesize("newton-tr", init="lqr", tol=1e-12, gradient_tol=1e-9, certify=True)
    assert abs(d.J - 27.152142540604) <= 1e-9 * d.J
    o = p.openloop("ddp", start=2)
    assert abs(o.J - 58.5875955858) <= 1e-8 * o.J
    # A static gain cannot beat its own start's optimised inputs.
    assert p.nonlinear().evaluate(d.K, start=2)[0] > o.J


def test_evaluate_gradient_products_and_simulate_run_through_the_file_plant(tmp_path):
    p = trajbench.Problem.load(FILE)
    assert p.has_dynamics and not trajbench.Problem.load(PENDULUM).has_dynamics
    nl = p.nonlinear()
    K, V = np.array([[20.0, 6.0]]), np.array([[1.0, -0.5]])
    e = p.evaluate(K)
    J, per_start = nl.evaluate(K)
    assert e.J == J and [s.J for s in e.starts] == per_start
    # As `trajbench eval`: the plant's J and its linearisation's beside it.
    ref = cli_json("eval", "problems/pendulum-nonlinear.toml", "--gain", write_gain(tmp_path / "k.csv", K))
    assert e.J == pytest.approx(ref["J"], rel=1e-12)
    assert e.J_linearised == pytest.approx(ref["J_linearised"], rel=1e-12) and abs(e.J_linearised - e.J) > 1e-4 * e.J
    assert np.array_equal(p.gradient(K), nl.gradient(K))
    assert np.array_equal(p.hessian_product(K, V), nl.hessian_product(K, V))
    x, u = p.simulate(K, start=1)
    x_ref, u_ref = nl.simulate(K, start=1)
    assert np.array_equal(x, x_ref) and np.array_equal(u, u_ref)
    assert trajbench.Problem.load(PENDULUM).evaluate(K).J_linearised is None


def test_what_is_for_linear_plants_refuses_a_nonlinear_plant():
    p = trajbench.Problem.load(FILE)
    with pytest.raises(trajbench.Error, match="dynamics: J_inf is for linear plants"):
        p.evaluate(0, infinite=True)
    with pytest.raises(trajbench.Error, match="f, jacobians"):
        p.nonlinear(lambda x, u: x)
    with pytest.raises(trajbench.Error, match="needs a nonlinear plant"):
        trajbench.Problem.load(PENDULUM).nonlinear()

