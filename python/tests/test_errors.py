"""Bad input raises trajbench.Error (a ValueError) with the command line's message."""

import numpy as np
import pytest

import trajbench
from conftest import ROOT, cli_error

A = np.array([[0.0, 1.0], [-2.0, -0.3]])
B = np.array([[0.0], [1.0]])


def toml_rows(m):
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) if np.isfinite(v) else "nan" for v in row) + "]" for row in np.atleast_2d(m)) + "]"


def plant_file(tmp_path, a=A, b=B, q="1.0", r="0.1", extra=""):
    p = tmp_path / "plant.toml"
    p.write_text(
        f'name = "bad"\n[plant]\na = {toml_rows(a)}\nb = {toml_rows(b)}\n{extra}\n'
        f'[[starts]]\nkind = "states"\nstates = [[1.0, 0.0]]\n[cost]\nstate = {q}\ninput = {r}\n[time]\nhorizon = 5.0\nstep = 0.01\n'
    )
    return p


def same_message(cli_msg, py_msg, key, keyword):
    """`FILE: key: text` from the CLI and `Problem.lti: keyword (key): text` from Python."""
    cli_text = cli_msg.split(f": {key}: ", 1)[1]
    assert py_msg == f"Problem.lti: {keyword} ({key}): {cli_text}", (cli_msg, py_msg)


@pytest.mark.parametrize(
    "case, file_kw, py_kw, key, keyword",
    [
        ("non-symmetric Q", dict(q="[[1.0, 2.0], [0.0, 1.0]]"), dict(Q=[[1.0, 2.0], [0.0, 1.0]]), "cost.state", "Q"),
        ("indefinite R", dict(r="-1.0"), dict(R=-1.0), "cost.input", "R"),
        ("NaN in A", dict(a=np.array([[0.0, np.nan], [-2.0, -0.3]])), dict(A=np.array([[0.0, np.nan], [-2.0, -0.3]])), "plant.a", "A"),
        ("B of the wrong height", dict(b=np.array([[0.0], [1.0], [2.0]])), dict(B=np.array([[0.0], [1.0], [2.0]])), "plant.b", "B"),
    ],
)
def test_problem_errors_match_the_cli(case, file_kw, py_kw, key, keyword, tmp_path):
    msg = cli_error("eval", plant_file(tmp_path, **file_kw))
    args = dict(A=A, B=B, Q=1.0, R=0.1, starts=[[1.0, 0.0]], horizon=5.0)
    args.update(py_kw)
    with pytest.raises(trajbench.Error) as info:
        trajbench.Problem.lti(args.pop("A"), args.pop("B"), **args)
    same_message(msg, str(info.value), key, keyword)
    assert isinstance(info.value, ValueError)


def test_gain_errors_name_the_shape_and_the_entry():
    p = trajbench.Problem.lti(A, B, Q=1.0, R=0.1, starts=[[1.0, 0.0]], horizon=5.0)
    with pytest.raises(trajbench.Error, match=r"^K: expected 1x2 \(inputs x outputs\), found 2x2$"):
        p.evaluate(np.ones((2, 2)))
    with pytest.raises(trajbench.Error, match=r"^K: entry \(0, 1\): expected a finite number, found NaN$"):
        p.gradient([[0.0, np.nan]])
    with pytest.raises(trajbench.Error, match="or 0"):
        p.evaluate(1.0)
    with pytest.raises(trajbench.Error, match="dimensions"):
        p.evaluate(np.zeros(2))
    with pytest.raises(trajbench.Error, match="start"):
        p.simulate(0, start=5)


@pytest.mark.parametrize(
    "flag, value, keyword, py_value",
    [("--tol", "0", "tol", 0.0), ("--method", "newton", "method", "newton"), ("--max-iter", "0", "max_iter", 0), ("--rule", "mean", "rule", "mean"), ("--time-limit", "0", "time_limit", 0.0)],
)
def test_option_errors_match_the_cli(flag, value, keyword, py_value):
    msg = cli_error("synthesize", "problems/two-masses.toml", flag, value, "--out", "/tmp/trajbench-never-written")
    assert msg.startswith(f"command line: {flag}: ")
    with pytest.raises(trajbench.Error) as info:
        trajbench.Problem.load(ROOT / "problems/two-masses.toml").synthesize(**{keyword: py_value})
    assert str(info.value) == f"keyword: {keyword}: " + msg[len(f"command line: {flag}: "):]


def test_a_missing_file_names_the_file():
    msg = cli_error("eval", "problems/none.toml")
    with pytest.raises(trajbench.Error) as info:
        trajbench.Problem.load("problems/none.toml")
    assert str(info.value) == msg


def test_unknown_keys_are_refused():
    with pytest.raises(trajbench.Error, match="unknown field"):
        trajbench.Problem.from_dict({"name": "x", "plant": {"a": [[0.0]], "b": [[1.0]], "d": 1}, "starts": [], "cost": {"state": 1, "input": 1}, "time": {"horizon": 1.0}})
