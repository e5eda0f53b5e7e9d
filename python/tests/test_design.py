"""synthesize / certify / openloop / compare / sweep against the command line."""

import csv
import json

import numpy as np
import pytest

import trajbench
from conftest import ROOT, cli, cli_error, cli_json, interrupt_after, write_gain


def read_gain(path):
    return np.array([[float(v) for v in row] for row in csv.reader(open(path))])


@pytest.mark.parametrize(
    "path, args, kw",
    [
        ("problems/paper-openloop.toml", ["--method", "bfgs", "--max-iter", "40"], dict(method="bfgs", max_iter=40)),
        ("problems/paper-fig1.toml", ["--method", "lbfgs", "--max-iter", "30", "--init", "lqr"], dict(method="lbfgs", max_iter=30, init="lqr")),
        ("problems/two-masses.toml", ["--method", "bb", "--rule", "rel", "--tol", "1e-9"], dict(method="bb", rule="rel", tol=1e-9)),
        ("problems/compleib/HE1.toml", ["--method", "bfgs", "--then-infinite", "--max-iter", "200"], dict(method="bfgs", then_infinite=True, max_iter=200)),
        # A J_inf design by newton-tr (J_inf's Hessian-vector products), certified on J_inf.
        (
            "problems/compleib/HE1.toml",
            ["--method", "newton-tr", "--then-infinite", "--max-iter", "200", "--certify"],
            dict(method="newton-tr", then_infinite=True, max_iter=200, certify=True),
        ),
        ("problems/two-masses.toml", ["--method", "newton-tr", "--max-iter", "20", "--certify"], dict(method="newton-tr", max_iter=20, certify=True)),
        # The COMPleib files' ln J, and J itself.
        ("problems/compleib/AC11.toml", ["--method", "lbfgs"], dict(method="lbfgs")),
        ("problems/compleib/AC11.toml", ["--method", "bfgs", "--scale", "linear"], dict(method="bfgs", scale="linear")),
        # A saddle left along its negative curvature: both phases in the log.
        (
            "problems/paper-table1.toml",
            ["--start", "0", "--rule", "rel", "--tol", "1e-14", "--max-iter", "300", "--certify"],
            dict(start=0, rule="rel", tol=1e-14, max_iter=300, certify=True),
        ),
    ],
)
def test_synthesize_matches_the_cli(path, args, kw, tmp_path):
    ref = cli_json("synthesize", path, *args, "--out", tmp_path)
    d = trajbench.Problem.load(ROOT / path).synthesize(**kw)
    np.testing.assert_allclose(d.K, read_gain(tmp_path / "gain.csv"), rtol=1e-12, atol=1e-300)
    assert d.J == pytest.approx(ref["J"], rel=1e-12)
    assert d.iterations == ref["iterations"] and d.termination == ref["termination"]
    assert "settings" in ref
    for key in ["cost_evaluations", "design_cost", "closed_loop", "J_inf", "warmup", "settings"]:
        if key in ref:
            assert _same(d.summary[key], ref[key]), key
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    log = d.log
    assert len(log["J"]) == len(rows)
    np.testing.assert_allclose(np.asarray(log["J"], float), [float(r["J"]) for r in rows], rtol=1e-12)
    if kw.get("certify"):
        assert len(d.summary["escapes"]) == len(ref["escapes"])
        for a, b in zip(d.summary["escapes"], ref["escapes"]):
            assert a["cost"] == pytest.approx(b["cost"], rel=1e-12)
        assert d.certificate["verdict"] == ref["certificate"]["verdict"]
        assert d.certificate["lambda_min"] == pytest.approx(ref["certificate"]["lambda_min"], rel=1e-9, abs=1e-12)


def _same(a, b):
    if isinstance(a, dict):
        return all(_same(a[k], b[k]) for k in b if k != "seconds")
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=1e-12)
    return a == b


def test_design_fields_and_dtypes():
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    d = p.synthesize(max_iter=10)
    assert isinstance(d.K, np.ndarray) and d.K.shape == p.gain_shape and d.K.dtype == np.float64
    assert set(d.parts) == set(p.cost_names)
    assert d.iterations == len(d.log["J"]) - 1
    assert d.closed_loop["continuous_abscissa"] is not None


def test_callback_sees_every_iteration_and_can_stop_the_run():
    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")
    seen = []

    def cb(r):
        seen.append(r["iteration"])
        return r["iteration"] == 4

    d = p.synthesize(method="bfgs", callback=cb)
    assert seen == [0, 1, 2, 3, 4]
    assert d.termination == "interrupted" and d.iterations == 4
    assert list(d.log["iteration"]) == seen

    def stop(r):
        if r["iteration"] == 2:
            raise StopIteration

    assert p.synthesize(method="lbfgs", callback=stop).iterations == 2


def test_an_error_in_the_callback_propagates():
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")

    def boom(r):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        p.synthesize(callback=boom)


def test_ctrl_c_through_a_callback_raises_interrupted_with_the_log(ctrl_c):
    import os
    import signal

    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")

    def cb(r):
        if r["iteration"] == 3:
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C sends

    with pytest.raises(KeyboardInterrupt) as info:
        p.synthesize(method="bfgs", max_iter=3000, tol=1e-300, rule="rel", callback=cb)
    e = info.value
    assert isinstance(e, trajbench.Interrupted)
    assert e.design.termination == "interrupted"
    assert 3 <= e.design.iterations <= 4 and len(e.design.log["J"]) == e.design.iterations + 1
    assert e.design.J == pytest.approx(p.evaluate(e.design.K).J, rel=1e-12)


def test_ctrl_c_without_a_callback_stops_a_long_design(ctrl_c):
    import os
    import signal
    import threading

    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            p.synthesize(method="bfgs", max_iter=3000, tol=1e-300, rule="rel")
    finally:
        timer.cancel()
    assert 0 < info.value.design.iterations < 3000


def test_ctrl_c_stops_an_open_loop_keeping_its_inputs(ctrl_c):
    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")
    timer = interrupt_after(0.5)
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            p.openloop(method="shooting", tol=1e-300, max_iter=10**7)
    finally:
        timer.cancel()
    o = info.value.result
    assert isinstance(o, trajbench.OpenLoop) and info.value.design is None
    assert o.summary["termination"] == "interrupted"
    assert 0 < o.summary["iterations"] < 10**7
    # What was reached: below the zero input's cost, and the cost of its own inputs.
    zero = p.openloop(method="shooting", max_iter=1)
    assert o.J < zero.log["J"][0]
    assert len(o.log["J"]) == o.summary["iterations"] + 1 and o.log["J"][-1] == pytest.approx(o.J, rel=1e-9)


def test_ctrl_c_stops_a_certificate(ctrl_c):
    import time

    # Table I's Hessian at K = 0 takes 361 products over 4000 steps (about 20 s).
    p = trajbench.Problem.load(ROOT / "problems/paper-table1.toml")
    timer = interrupt_after(0.5)
    began = time.monotonic()
    try:
        # The certificate's own KeyboardInterrupt, with its message: not Python's, which
        # would come only after the certificate had finished.
        with pytest.raises(KeyboardInterrupt, match="certify: interrupted before the Hessian was formed"):
            p.certify(0)
    finally:
        timer.cancel()
    assert time.monotonic() - began < 5.0


def test_ctrl_c_during_a_designs_certificate_keeps_the_design(ctrl_c):
    import time

    # One iteration over Table I's 40 starts, then its certificate (about 20 s).
    p = trajbench.Problem.load(ROOT / "problems/paper-table1.toml")
    timer = interrupt_after(1.0)
    began = time.monotonic()
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            p.synthesize(method="bfgs", max_iter=1, certify=True)
    finally:
        timer.cancel()
    assert time.monotonic() - began < 6.0
    d = info.value.design
    # The design is whole: it ended on its own, and its summary says why it has no
    # certificate.
    assert d.termination == "max_iterations" and d.iterations == 1
    assert d.summary["certificate"] is None and d.summary["escapes"] == []
    assert "the certificate was stopped before its Hessian was formed" in d.summary["certificate_error"]
    assert d.J == pytest.approx(p.evaluate(d.K).J, rel=1e-12)


def test_an_exception_from_a_signal_handler_stops_an_open_loop_and_is_raised():
    import signal

    def alarm(signum, frame):
        raise RuntimeError("from the alarm handler")

    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, 0.3)
    try:
        with pytest.raises(RuntimeError, match="from the alarm handler"):
            p.openloop(method="shooting", tol=1e-300, max_iter=10**7)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def test_ctrl_c_stops_every_run_of_a_comparison(ctrl_c):
    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")
    timer = interrupt_after(0.5)
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            p.compare(max_iter=100_000, methods=["bfgs"])
    finally:
        timer.cancel()
    rows = info.value.result
    assert {r["kind"] for r in rows} >= {"feedback", "open loop"}
    assert any(r["termination"] == "interrupted" for r in rows), rows
    # An interrupted comparison certifies nothing.
    assert all(r["certificate"] is None for r in rows if r["termination"] == "interrupted")


def test_ctrl_c_stops_a_sweep_keeping_the_designs_begun(ctrl_c):
    p = trajbench.Problem.load(ROOT / "problems/paper-table1.toml")
    timer = interrupt_after(0.5)
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            # Steepest descent to a tolerance it never meets: the first design runs on.
            trajbench.sweep(p, ["sd"], tol=1e-300, rule="rel", max_iter=10**6, jobs=1)
    finally:
        timer.cancel()
    records = info.value.result
    assert len(records) == 1, records
    assert records[-1]["termination"] == "interrupted" and not records[-1]["error"]


def test_certify_matches_the_cli(tmp_path):
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    k = p.synthesize(max_iter=50).K
    ref = cli_json("certify", "problems/two-masses.toml", "--gain", write_gain(tmp_path / "k.csv", k))
    c = p.certify(k)
    assert c["verdict"] == ref["verdict"] and c["free"] == ref["free"]
    assert c["gradient_norm"] == pytest.approx(ref["gradient_norm"], rel=1e-12)
    assert c["lambda_max"] == pytest.approx(ref["lambda_max"], rel=1e-12)
    assert c["objective"] == "J_h"
    # The same gain on J_inf (certify --infinite).
    ref = cli_json("certify", "problems/two-masses.toml", "--infinite", "--gain", write_gain(tmp_path / "k.csv", k))
    c = p.certify(k, infinite=True)
    assert c["objective"] == ref["objective"] == "J_inf" and c["verdict"] == ref["verdict"]
    assert c["cost"] == pytest.approx(p.evaluate(k, infinite=True).J_inf, rel=1e-12)
    assert c["gradient_norm"] == pytest.approx(ref["gradient_norm"], rel=1e-12)
    assert c["lambda_min"] == pytest.approx(ref["lambda_min"], rel=1e-12)


@pytest.mark.parametrize("method, extra", [("transcription", []), ("shooting", ["--max-iter", "200"])])
def test_openloop_matches_the_cli(method, extra, tmp_path):
    ref = cli_json("openloop", "problems/paper-openloop.toml", "--method", method, *extra, "--out", tmp_path)
    kw = {"max_iter": 200} if extra else {}
    r = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml").openloop(method=method, **kw)
    assert r.J == pytest.approx(ref["J"], rel=1e-12)
    assert r.summary["iterations"] == ref["iterations"]
    assert r.summary["rounding_sensitivity"] == pytest.approx(ref["rounding_sensitivity"], rel=1e-9)
    assert r.summary["rounding_sensitivity"] < 1e-13 and "warning" not in r.summary
    rows = list(csv.reader(open(tmp_path / "inputs.csv")))[1:]
    np.testing.assert_allclose(r.inputs, [[float(v) for v in row[1:]] for row in rows], rtol=1e-12, atol=1e-14)
    assert r.states.shape[1] == 27 and r.inputs.shape[1] == 18


def test_openloop_ddp_returns_the_gains_the_cli_writes(tmp_path):
    ref = cli_json("openloop", "problems/compleib/HE2.toml", "--method", "ddp", "--out", tmp_path)
    r = trajbench.Problem.load(ROOT / "problems/compleib/HE2.toml").openloop(method="ddp")
    assert r.J == pytest.approx(ref["J"], rel=1e-12)
    rows = list(csv.reader(open(tmp_path / "gains.csv")))
    m, nu, nx = r.gains.shape
    assert (m, nu * nx) == (len(rows) - 1, len(rows[0]) - 1)
    np.testing.assert_allclose(r.gains.reshape(m, nu * nx), [[float(v) for v in row[1:]] for row in rows[1:]], rtol=1e-12, atol=1e-14)
    assert "backward pass" in r.summary["time_varying_feedback"]["computed"]
    assert trajbench.Problem.load(ROOT / "problems/compleib/HE2.toml").openloop().gains is None


def test_an_open_loop_cost_the_plant_amplifies_carries_a_warning():
    # COMPleib AC11 grows by e^54 over the horizon: one rounding unit in the inputs moves J.
    r = trajbench.Problem.load(ROOT / "problems/compleib/AC11.toml").openloop(method="ddp")
    assert r.summary["rounding_sensitivity"] > 0.1
    assert "not reproducible in any digit" in r.summary["warning"]


def test_compare_matches_the_cli(tmp_path):
    cli("compare", "problems/paper-openloop.toml", "--max-iter", "15", "--trials", "0", "--out", tmp_path)
    ref = list(csv.DictReader(open(tmp_path / "compare.csv")))
    rows = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml").compare(max_iter=15)
    assert len(rows) == len(ref)
    for a, b in zip(rows, ref):
        assert (a["kind"], a["method"], a["init"]) == (b["kind"], b["method"], b["init"])
        assert a["J"] == pytest.approx(float(b["J"]), rel=1e-12)
        assert a["iterations"] == int(b["iterations"])
        assert (a["certificate"] or "") == b["certificate"]
        assert a["rounding"] == (float(b["rounding"]) if b["rounding"] else None)
    assert {r["kind"] for r in rows} == {"feedback", "open loop", "time-varying feedback"}


def test_compare_methods_match_the_cli(tmp_path):
    cli("compare", "problems/two-masses.toml", "--methods", "gauss-newton,bb", "--max-iter", "20", "--trials", "0", "--out", tmp_path)
    ref = [r for r in csv.DictReader(open(tmp_path / "compare.csv")) if r["kind"] == "feedback"]
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    rows = [r for r in p.compare(max_iter=20, methods=["gauss-newton", "bb"]) if r["kind"] == "feedback"]
    assert [(r["method"], r["init"]) for r in rows] == [(b["method"], b["init"]) for b in ref]
    assert {r["method"] for r in rows} == {"gauss-newton", "bb"}
    for a, b in zip(rows, ref):
        assert a["J"] == pytest.approx(float(b["J"]), rel=1e-12)
    with pytest.raises(ValueError, match="methods"):
        p.compare(methods=["bfgs", "bfgs"])


def test_compare_open_loop_methods_match_the_cli(tmp_path):
    args = ["--methods", "bfgs", "--open-loop", "ddp,transcription", "--max-iter", "20", "--trials", "0"]
    cli("compare", "problems/two-masses.toml", *args, "--out", tmp_path)
    ref = list(csv.DictReader(open(tmp_path / "compare.csv")))
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    rows = p.compare(max_iter=20, methods=["bfgs"], open_loop=["ddp", "transcription"])
    assert [(r["kind"], r["method"], r["init"]) for r in rows] == [(b["kind"], b["method"], b["init"]) for b in ref]
    assert {r["method"] for r in rows if r["kind"] == "open loop"} == {"ddp", "transcription"}
    for a, b in zip(rows, ref):
        assert a["J"] == pytest.approx(float(b["J"]), rel=1e-12)
    with pytest.raises(ValueError, match="open_loop"):
        p.compare(open_loop=["ddp", "ddp"])
    with pytest.raises(ValueError, match="open_loop"):
        p.compare(open_loop=["multiple-shooting"])


def test_compare_shooting_coordinates_and_ddp_hessian_match_the_cli(tmp_path):
    args = ["--methods", "bfgs", "--open-loop", "shooting,ddp", "--max-iter", "20", "--trials", "0"]
    extra = ["--shooting-coordinates", "riccati", "--ddp-hessian", "exact"]
    cli("compare", "problems/two-masses.toml", *args, *extra, "--out", tmp_path)
    ref = list(csv.DictReader(open(tmp_path / "compare.csv")))
    assert "DDP (exact stage Hessians: DDP proper)" in open(tmp_path / "compare.md").read()
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    rows = p.compare(
        max_iter=20, methods=["bfgs"], open_loop=["shooting", "ddp"], shooting_coordinates="riccati", ddp_hessian="exact"
    )
    assert len(rows) == len(ref)
    inputs = p.compare(max_iter=20, methods=["bfgs"], open_loop=["shooting"])
    for a, b in zip(rows, ref):
        assert (a["method"], a["init"], a["iterations"]) == (b["method"], b["init"], int(b["iterations"]))
        assert a["J"] == pytest.approx(float(b["J"]), rel=1e-12)
    def shooting_from_zero(rs):
        return [r for r in rs if r["kind"] == "open loop" and r["method"] == "shooting" and r["init"] == "zero"]

    (riccati,), (plain,) = shooting_from_zero(rows), shooting_from_zero(inputs)
    assert riccati["iterations"] < plain["iterations"]
    with pytest.raises(ValueError, match="shooting_coordinates"):
        p.compare(shooting_coordinates="states")
    with pytest.raises(ValueError, match="ddp_hessian"):
        p.compare(ddp_hessian="newton")


def test_sweep_matches_the_cli(tmp_path):
    cli("sweep", "problems/paper-table1.toml", "--methods", "bb,bfgs", "--max-iter", "15", "--out", tmp_path)
    ref = list(csv.DictReader(open(tmp_path / "runs.csv")))
    recs = trajbench.sweep(trajbench.Problem.load(ROOT / "problems/paper-table1.toml"), ["bb", "bfgs"], max_iter=15, jobs=2)
    assert len(recs) == len(ref)
    by_key = {r["key"]: r for r in ref}
    for r in recs:
        b = by_key[r["key"]]
        assert r["J"] == pytest.approx(float(b["J"]), rel=1e-12)
        assert r["iterations"] == int(b["iterations"])


def test_escapes_need_certify():
    p = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    with pytest.raises(ValueError, match="escapes"):
        p.synthesize(escapes=1)


def test_a_symmetric_design_matches_the_cli_and_is_a_certified_local_minimum(tmp_path):
    # Figure 1 over the symmetric gains (one own-robot block, one block on the other
    # robots): newton-tr reaches a local minimum that the certificate confirms.
    args = ["--mask", "symmetric", "--method", "newton-tr", "--rule", "stationary", "--tol", "1e-9", "--certify"]
    ref = cli_json("synthesize", "problems/paper-fig1.toml", *args, "--out", tmp_path)
    p = trajbench.Problem.load(ROOT / "problems/paper-fig1.toml").with_structure("symmetric")
    assert p.structure == "symmetric" and p.mask is None
    d = p.synthesize(method="newton-tr", rule="stationary", tol=1e-9, certify=True)
    np.testing.assert_allclose(d.K, read_gain(tmp_path / "gain.csv"), rtol=1e-12, atol=1e-300)
    assert d.iterations == ref["iterations"]
    assert d.certificate["verdict"] == ref["certificate"]["verdict"] == "local minimum"
    assert d.certificate["free"] == 108
    # Every robot's own block is the same matrix.
    assert np.array_equal(d.K[:6, :9], d.K[6:12, 9:18])
    with pytest.raises(ValueError, match="--mask"):
        trajbench.Problem.load(ROOT / "problems/two-masses.toml").with_structure("symmetric")


def test_all_state_products_are_the_cli_flag_and_agree_with_the_reduced_ones(tmp_path):
    args = ["--mask", "symmetric", "--method", "newton-tr", "--rule", "stationary", "--tol", "1e-9", "--all-state-products"]
    ref = cli_json("synthesize", "problems/paper-fig1.toml", *args, "--out", tmp_path)
    base = trajbench.Problem.load(ROOT / "problems/paper-fig1.toml").with_structure("symmetric")
    p = base.with_all_state_products()
    d = p.synthesize(method="newton-tr", rule="stationary", tol=1e-9)
    np.testing.assert_allclose(d.K, read_gain(tmp_path / "gain.csv"), rtol=1e-12, atol=1e-300)
    assert d.iterations == ref["iterations"]
    # The two kinds of product agree to round-off at the design, along an in-plane
    # direction (the gain's own) and an out-of-plane one (every entry).
    for V in (d.K, np.ones_like(d.K)):
        a, b = p.hessian_product(d.K, V), p.with_all_state_products(False).hessian_product(d.K, V)
        assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max()


def test_a_solver_table_from_a_dict_is_the_files(tmp_path):
    # The same [solver] table from a problem file (CLI) and from a dict (Python): the
    # same run, and a different one from the defaults'.
    table = "\n[solver.newton_tr]\nmax_cg = 1\nfirst_radius = 0.01\n"
    path = tmp_path / "two-masses-solver.toml"
    text = (ROOT / "problems/two-masses.toml").read_text().replace('"two-masses/', f'"{ROOT}/problems/two-masses/')
    path.write_text(text + table)
    ref = cli_json("synthesize", path, "--method", "newton-tr", "--max-iter", "50", "--out", tmp_path / "run")
    base = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    p = base.with_solver({"newton_tr": {"max_cg": 1, "first_radius": 0.01}})
    d = p.synthesize(method="newton-tr", max_iter=50)
    np.testing.assert_allclose(d.K, read_gain(tmp_path / "run" / "gain.csv"), rtol=1e-12, atol=1e-300)
    assert d.iterations == ref["iterations"]
    assert base.synthesize(method="newton-tr", max_iter=50).iterations != d.iterations
    with pytest.raises(ValueError, match=r"solver\.newton_tr\.max_cg: expected at least 1"):
        base.with_solver({"newton_tr": {"max_cg": 0}})
    with pytest.raises(ValueError, match="unknown field `max_cgg`"):
        base.with_solver({"newton_tr": {"max_cgg": 3}})


def test_the_minimiser_sees_ln_j_where_the_file_or_the_keyword_says_so(tmp_path):
    # AC11 is unstable at K = 0 (J_h = 2.3e47): on J, bfgs stops at 27.42; on ln J (the
    # COMPleib files' scale) it reaches 3.0089. The log and J stay in J either way.
    p = trajbench.Problem.load(ROOT / "problems/compleib/AC11.toml")
    log = p.synthesize(method="bfgs")
    lin = p.synthesize(method="bfgs", scale="linear")
    assert log.summary["settings"]["solver"]["scale"] == "log"
    assert lin.summary["settings"]["solver"]["scale"] == "linear"
    assert log.J < 3.01 and lin.J > 27.0
    assert log.log["J"][0] == lin.log["J"][0] > 1e40
    assert p.synthesize(method="bfgs", scale="log").J == log.J
    two = trajbench.Problem.load(ROOT / "problems/two-masses.toml")
    assert two.with_solver({"scale": "log"}).synthesize(max_iter=5).summary["settings"]["solver"]["scale"] == "log"
    with pytest.raises(ValueError, match="scale.*expected `linear` or `log`, found `cubic`"):
        p.synthesize(scale="cubic")
    with pytest.raises(ValueError, match=r"solver\.scale"):
        two.with_solver({"scale": "cubic"})
    on_log = trajbench.sweep(p, ["bfgs"], max_iter=300)
    on_j = trajbench.sweep(p, ["bfgs"], max_iter=300, scale="linear")
    assert len(on_log) == len(on_j) == 5
    assert all(a["key"] != b["key"] for a, b in zip(on_log, on_j)), "the scale is part of a design's key"
    assert any(abs(a["J"] - b["J"]) > 1e-6 * abs(b["J"]) for a, b in zip(on_log, on_j))


@pytest.mark.parametrize("system", ["AC15", "AC16"])
def test_benchmark_matches_the_cli(system, tmp_path):
    path = f"problems/compleib/{system}.toml"
    cli("benchmark", path, "--out", tmp_path)
    ref = next(csv.DictReader(open(tmp_path / "benchmark.csv")))
    row = trajbench.Problem.load(ROOT / path).benchmark()
    assert set(row) == set(ref) - {"interrupted"} | {"K_h", "K_inf"}
    for key, file in [("K_h", "jh"), ("K_inf", "jinf")]:
        assert np.array_equal(row.pop(key), read_gain(tmp_path / "gains" / f"{system}-{file}.csv")), key
    for key, value in ref.items():
        if key.endswith("seconds") or key == "interrupted":
            continue
        got = row[key]
        if isinstance(got, bool):
            assert str(got).lower() == value, key
        elif isinstance(got, (int, float)):
            assert got == pytest.approx(float(value), rel=1e-12), key
        else:
            assert (got or "") == value, key
    # AC16's C is invertible: its LQR fit is the full-state optimum, at the bound.
    assert row["verdict"] == ("global minimum" if system == "AC16" else "local minimum")


def test_benchmark_refuses_what_the_cli_refuses():
    p = trajbench.Problem.load(ROOT / "problems/compleib/AC15.toml")
    for flag, value, keyword, py_value in [("--seconds", "0", "seconds", 0.0), ("--scale", "cubic", "scale", "cubic")]:
        msg = cli_error("benchmark", "problems/compleib/AC15.toml", flag, value, "--out", "/tmp/trajbench-never-written")
        assert msg.startswith(f"command line: {flag}: ")
        with pytest.raises(trajbench.Error) as info:
            p.benchmark(**{keyword: py_value})
        assert str(info.value) == f"keyword: {keyword}: " + msg[len(f"command line: {flag}: "):]
    # A discrete plant has no J_inf: the row says so, as the CLI's does.
    d = trajbench.Problem.lti(Ad=[[0.9]], Bd=[[0.1]], starts=[[1.0]], horizon=1.0, step=0.1)
    row = d.benchmark()
    assert "plant" in row["error"] and "continuous" in row["error"] and row["j_inf"] is None
    assert row["K_h"] is None and row["K_inf"] is None


def test_ctrl_c_stops_a_benchmark_keeping_the_row_reached(ctrl_c):
    # BDT2 (82 states): its finite phase runs to its 30 s budget.
    p = trajbench.Problem.load(ROOT / "problems/compleib/BDT2.toml")
    timer = interrupt_after(1.0)
    try:
        with pytest.raises(trajbench.Interrupted) as info:
            p.benchmark()
    finally:
        timer.cancel()
    row = info.value.result
    assert row["name"] == "BDT2" and row["finite_termination"] == "interrupted"
    assert 0 < row["finite_iterations"] and row["seconds"] < 10
