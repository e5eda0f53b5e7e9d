"""Problems built from arrays and keywords equal the problem files they mirror."""

import tomllib

import numpy as np
import pytest

import trajbench
from conftest import ROOT, cli_json


def test_from_dict_of_a_problem_file_is_that_problem():
    for name in ["paper-openloop", "paper-table1", "two-masses"]:
        path = ROOT / "problems" / f"{name}.toml"
        spec = tomllib.loads(path.read_text())
        p = trajbench.Problem.from_dict(spec, base=path.parent)
        assert p.evaluate(0).J == trajbench.Problem.load(path).evaluate(0).J


def test_team_builder_with_keywords_is_the_paper_problem():
    p = trajbench.Problem.team(
        robots=3,
        dim=3,
        variant="paper",
        mass=1.0,
        damping=2 * np.sqrt(3.0),
        stiffness=3.0,
        edges=[[0, 1], [0, 2], [1, 2]],
        goal=[[0.0, 2.0, 0.0], [0.0, 3.0, 0.0], [np.sqrt(3.0) / 2, 2.5, 0.0]],
        starts=[{"kind": "centroids", "centroids": [[0.0, 0.0]], "rotation": np.pi / 2}],
        state=0.01,
        input=5.0,
        terminal=10.0,
        rigidity=40.0,
        horizon=20.0,
        step=0.01,
    )
    ref = cli_json("eval", "problems/paper-openloop.toml")
    e = p.evaluate(0)
    assert e.J == pytest.approx(ref["J"], rel=1e-12)
    assert (p.nx, p.nu, p.ny) == (27, 18, 27)


def test_lti_from_arrays_is_the_csv_problem():
    a = np.loadtxt(ROOT / "problems/two-masses/A.csv", delimiter=",")
    b = np.loadtxt(ROOT / "problems/two-masses/B.csv", delimiter=",", ndmin=2)
    c = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    p = trajbench.Problem.lti(a, b, c, Q=1.0, R=0.1, X0=np.eye(4), horizon=20.0, step=0.01, rule="rel", tol=1e-10)
    q = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    k = np.array([[0.3, -0.1]])
    assert p.evaluate(k).J == q.evaluate(k).J
    np.testing.assert_array_equal(p.gradient(k), q.gradient(k))
    assert p.synthesize(max_iter=20).J == q.synthesize(max_iter=20).J


def test_lti_mask_discrete_plant_and_infinite_horizon():
    rng = np.random.default_rng(7)
    ad = 0.9 * np.eye(3) + 0.05 * rng.standard_normal((3, 3))
    bd = rng.standard_normal((3, 2))
    mask = np.array([[1, 0, 1], [0, 1, 0]], dtype=bool)
    p = trajbench.Problem.lti(Ad=ad, Bd=bd, Q=np.diag([1.0, 2.0, 3.0]), R=0.5, starts=np.eye(3), horizon=2.0, step=0.01, mask=mask)
    np.testing.assert_array_equal(p.mask, mask)
    d = p.synthesize(max_iter=50)
    assert np.all(d.K[~mask] == 0.0) and d.J < p.evaluate(0).J
    a = np.array([[0.0, 1.0], [2.0, -1.0]])  # unstable: J_inf(0) is infinite
    q = trajbench.Problem.lti(a, np.array([[0.0], [1.0]]), Q=1.0, R=1.0, X0=np.eye(2), horizon="infinite")
    e = q.evaluate(0)
    assert q.infinite and e.unstable and e.J == np.inf
    with pytest.raises(trajbench.Error, match="not Hurwitz"):
        q.gradient(0)
    stab = q.synthesize()
    assert stab.J_inf is not None and np.isfinite(stab.J_inf)
