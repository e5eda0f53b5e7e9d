#!/usr/bin/env python3
"""An independent implementation of docs/problem.md section 8 (general LTI problems),
written with NumPy and SciPy only, that produces the reference values trajbench's tests
compare against (tests/reference_lti.rs).

It writes random problems (problem files, gain files, matrices as CSV and NPY) into
tests/data/lti/ and their costs into tests/data/lti/expected.json:

- J_h: zero-order hold by one matrix exponential of [[A, B], [0, 0]] h (scipy.linalg.expm),
  a plain loop over the grid with u_k = u_e - K C (x_k - x_e), the trapezoid weights
  h/2, h, ..., h, h/2 and the terminal weight;
- J_inf: two continuous Lyapunov equations (scipy.linalg.solve_continuous_lyapunov).

It also computes the full-state LQR bound trace(X0' X X0) / m of a few bundled COMPleib
problems with scipy.linalg.solve_continuous_are, reading the problem files themselves
(tests/data/compleib/bounds.json).

Nothing here shares code with trajbench. Rerun (from the repository root) with
    python3 tests/reference/lti_reference.py
after `pip install numpy scipy`; the output is deterministic (seeded).
"""

import json
import os
import tomllib

import numpy as np
import scipy.linalg as sl

OUT = os.path.join(os.path.dirname(__file__), "..", "data", "lti")


def rows(m):
    m = np.atleast_2d(m)
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in m) + "]"


def vec(v):
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def write_csv(path, m):
    with open(path, "w") as f:
        for r in np.atleast_2d(m):
            f.write(",".join(repr(float(v)) for v in r) + "\n")


def psd(rng, n, rank=None, shift=0.0):
    f = rng.standard_normal((rank or n, n))
    return f.T @ f + shift * np.eye(n)


def zoh(a, b, h):
    nx, nu = b.shape
    m = np.zeros((nx + nu, nx + nu))
    m[:nx, :nx] = a * h
    m[:nx, nx:] = b * h
    e = sl.expm(m)
    return e[:nx, :nx], e[:nx, nx:]


def j_h(p, k):
    """Mean over the starts of J_h and its parts, and the per-start totals."""
    ad, bd = (p["ad"], p["bd"]) if p["discrete"] else zoh(p["a"], p["b"], p["h"])
    c = p["c"] if p["c"] is not None else np.eye(ad.shape[0])
    steps = int(round(p["T"] / p["h"]))
    parts = {"terminal": 0.0, "input": 0.0, "state": 0.0, "cross": 0.0}
    totals = []
    for x0 in p["starts"]:
        x = np.array(x0, dtype=float)
        own = dict.fromkeys(parts, 0.0)
        for step in range(steps + 1):
            xt = x - p["x_e"]
            u = p["u_e"] - k @ (c @ xt)
            ut = u - p["u_e"]
            w = p["h"] * (0.5 if step in (0, steps) else 1.0)
            own["state"] += w * xt @ p["q"] @ xt
            own["input"] += w * ut @ p["r"] @ ut
            own["cross"] += w * 2.0 * xt @ p["n"] @ ut
            if step == steps:
                own["terminal"] += xt @ p["s"] @ xt
                break
            x = ad @ x + bd @ u
        totals.append(sum(own.values()))
        for key in parts:
            parts[key] += own[key] / len(p["starts"])
    return sum(parts.values()), parts, totals


def j_inf(p, k):
    """J_inf = tr(P W) with A_cl' P + P A_cl + Q_cl = 0, or inf when A_cl is not Hurwitz."""
    c = p["c"] if p["c"] is not None else np.eye(p["a"].shape[0])
    kc = k @ c
    acl = p["a"] - p["b"] @ kc
    if np.max(np.linalg.eigvals(acl).real) >= 0.0:
        return float("inf"), [float("inf")] * len(p["starts"])
    qcl = p["q"] - p["n"] @ kc - kc.T @ p["n"].T + kc.T @ p["r"] @ kc
    pm = sl.solve_continuous_lyapunov(acl.T, -qcl)
    dev = [np.array(x0) - p["x_e"] for x0 in p["starts"]]
    per = [float(d @ pm @ d) for d in dev]
    return float(np.mean(per)), per


def problem_file(name, p, files):
    """The TOML text of problem p; `files` maps a key to a file name to use instead of
    inline rows."""
    def val(key, m):
        return '{ file = "%s" }' % files[key] if key in files else rows(m)

    t = [f'name = "{name}"', "", "[plant]"]
    if p["discrete"]:
        t += [f"ad = {val('a', p['ad'])}", f"bd = {val('b', p['bd'])}"]
    else:
        t += [f"a = {val('a', p['a'])}", f"b = {val('b', p['b'])}"]
    if p["c"] is not None:
        t.append(f"c = {rows(p['c'])}")
    if np.any(p["x_e"]):
        t.append(f"x_e = {vec(p['x_e'])}")
        t.append(f"u_e = {vec(p['u_e'])}")
    t.append("")
    if p["start_kind"] == "columns":
        x0 = np.array([np.array(s) - p["x_e"] for s in p["starts"]]).T
        t += ["[[starts]]", 'kind = "columns"', f"matrix = {val('x0', x0)}"]
    else:
        t += ["[[starts]]", 'kind = "states"', f"states = {rows(np.array(p['starts']))}"]
    t += ["", "[cost]"]
    if "qf" in p:
        t.append(f"state = {{ factor = {rows(p['qf'])} }}")
    else:
        t.append(f"state = {rows(p['q'])}")
    t.append(f"input = {rows(p['r'])}")
    if np.any(p["n"]):
        t.append(f"cross = {rows(p['n'])}")
    if np.any(p["s"]):
        t.append(f"terminal = {rows(p['s'])}")
    horizon = '"infinite"' if p.get("infinite") else repr(p["T"])
    t += ["", "[time]", f"horizon = {horizon}", f"step = {p['h']!r}"]
    if p.get("infinite"):
        t.append(f"warmup = {p['T']!r}")
    if "mask" in p:
        t += ["", "[synthesis]", f'mask = "{name}-mask.csv"']
    return "\n".join(t) + "\n"


def make(rng):
    probs = {}

    # 1: continuous, state feedback, dense Q, R, diagonal S, three explicit starts.
    nx, nu = 5, 2
    a = rng.standard_normal((nx, nx)) - 1.5 * np.eye(nx)
    probs["lti-state"] = dict(
        discrete=False, a=a, b=rng.standard_normal((nx, nu)), c=None,
        x_e=np.zeros(nx), u_e=np.zeros(nu),
        starts=[rng.standard_normal(nx).tolist() for _ in range(3)], start_kind="states",
        q=psd(rng, nx), r=psd(rng, nu, shift=0.5), n=np.zeros((nx, nu)), s=np.diag(rng.uniform(0.5, 2.0, nx)),
        T=2.0, h=0.01)

    # 2: continuous, output feedback, cross weight, equilibrium, starts as columns, mask.
    nx, nu, ny = 6, 2, 3
    a = rng.standard_normal((nx, nx))
    a -= (np.max(np.linalg.eigvals(a).real) + 1.0) * np.eye(nx)
    b = rng.standard_normal((nx, nu))
    u_e = rng.standard_normal(nu)
    x_e = -np.linalg.solve(a, b @ u_e)
    joint = psd(rng, nx + nu, shift=0.3)
    probs["lti-output"] = dict(
        discrete=False, a=a, b=b, c=rng.standard_normal((ny, nx)),
        x_e=x_e, u_e=u_e,
        starts=[(x_e + rng.standard_normal(nx)).tolist() for _ in range(4)], start_kind="columns",
        q=joint[:nx, :nx], r=joint[nx:, nx:], n=joint[:nx, nx:], s=psd(rng, nx, rank=2),
        T=1.5, h=0.005, mask=(rng.uniform(size=(nu, ny)) > 0.3).astype(float))

    # 3: discrete plant, output feedback, cross weight, equilibrium.
    nx, nu, ny = 4, 1, 2
    ad = 0.3 * rng.standard_normal((nx, nx)) + 0.5 * np.eye(nx)
    bd = rng.standard_normal((nx, nu))
    u_e = rng.standard_normal(nu)
    x_e = np.linalg.solve(np.eye(nx) - ad, bd @ u_e)
    joint = psd(rng, nx + nu, shift=0.2)
    probs["lti-discrete"] = dict(
        discrete=True, ad=ad, bd=bd, c=rng.standard_normal((ny, nx)),
        x_e=x_e, u_e=u_e,
        starts=[(x_e + rng.standard_normal(nx)).tolist() for _ in range(2)], start_kind="states",
        q=joint[:nx, :nx], r=joint[nx:, nx:], n=joint[:nx, nx:], s=np.eye(nx),
        T=1.0, h=0.1)

    # 4: infinite horizon, output feedback, cross weight, equilibrium, factored Q,
    # matrices A (CSV) and B (NPY) in files.
    nx, nu, ny = 7, 3, 4
    a = rng.standard_normal((nx, nx))
    a -= (np.max(np.linalg.eigvals(a).real) + 0.5) * np.eye(nx)
    b = rng.standard_normal((nx, nu))
    u_e = rng.standard_normal(nu)
    x_e = -np.linalg.solve(a, b @ u_e)
    qf = rng.standard_normal((3, nx))
    q = qf.T @ qf
    r = psd(rng, nu, shift=1.0)
    n = 0.2 * qf.T @ rng.standard_normal((3, nu))
    # keep [Q N; N' R] >= 0: R >= N' Q^+ N holds for this N = Q-range times a small factor
    probs["lti-infinite"] = dict(
        discrete=False, a=a, b=b, c=rng.standard_normal((ny, nx)),
        x_e=x_e, u_e=u_e,
        starts=[(x_e + rng.standard_normal(nx)).tolist() for _ in range(3)], start_kind="columns",
        q=q, qf=qf, r=r, n=n, s=np.zeros((nx, nx)), T=3.0, h=0.01, infinite=True,
        files={"a": "lti-infinite-A.csv", "b": "lti-infinite-B.npy", "x0": "lti-infinite-X0.csv"})
    return probs


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(20261216)
    expected = {}
    for name, p in make(rng).items():
        files = p.get("files", {})
        if "a" in files:
            write_csv(os.path.join(OUT, files["a"]), p["a"])
        if "b" in files:
            np.save(os.path.join(OUT, files["b"]), np.asfortranarray(p["b"]))
        if "x0" in files:
            write_csv(os.path.join(OUT, files["x0"]), np.array([np.array(s) - p["x_e"] for s in p["starts"]]).T)
        with open(os.path.join(OUT, f"{name}.toml"), "w") as f:
            f.write(problem_file(name, p, files))
        nu = p["b"].shape[1] if not p["discrete"] else p["bd"].shape[1]
        nx = p["a"].shape[0] if not p["discrete"] else p["ad"].shape[0]
        ny = p["c"].shape[0] if p["c"] is not None else nx
        if "mask" in p:
            write_csv(os.path.join(OUT, f"{name}-mask.csv"), p["mask"])
        gains = {"small": 0.1 * rng.standard_normal((nu, ny)), "zero": np.zeros((nu, ny))}
        if not p["discrete"]:
            gains["destabilising"] = -20.0 * np.ones((nu, ny))
        entry = {}
        for label, k in gains.items():
            if "mask" in p:
                k = k * p["mask"]
            gain_file = f"{name}-gain-{label}.csv"
            write_csv(os.path.join(OUT, gain_file), k)
            e = {"gain": gain_file}
            if not p.get("infinite") and label != "destabilising":
                total, parts, per = j_h(p, k)
                e["J"] = total
                e["parts"] = parts
                e["starts"] = per
            if not p["discrete"]:
                # JSON has no infinity: null stands for J_inf = +inf (not Hurwitz).
                total, per = j_inf(p, k)
                finite = np.isfinite(total)
                e["J_inf"] = total if finite else None
                e["starts_inf"] = per if finite else [None] * len(per)
            entry[label] = e
        expected[name] = entry
    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=1, sort_keys=True, allow_nan=False)
        f.write("\n")


def read_matrix(value, base):
    """A problem-file matrix: rows inline, or { file = "X.csv" }."""
    if isinstance(value, dict):
        return np.loadtxt(os.path.join(base, value["file"]), delimiter=",", ndmin=2)
    return np.array(value, dtype=float)


def compleib_bounds():
    """The full-state LQR value trace(X0' X X0) / m of a few bundled COMPleib problems,
    with SciPy's Riccati solver, read from the problem files themselves."""
    base = os.path.join(os.path.dirname(__file__), "..", "..", "problems", "compleib")
    out = {}
    for name in ["AC15", "AC5", "HE1", "JE1", "BDT2", "HF1", "DIS1"]:
        with open(os.path.join(base, f"{name}.toml"), "rb") as f:
            t = tomllib.load(f)
        a = read_matrix(t["plant"]["a"], base)
        b = read_matrix(t["plant"]["b"], base)
        c1 = read_matrix(t["cost"]["state"]["factor"], base)
        r = read_matrix(t["cost"]["input"], base)
        n = read_matrix(t["cost"]["cross"], base) if "cross" in t["cost"] else np.zeros(b.shape)
        x0 = read_matrix(t["starts"][0]["matrix"], base)
        x = sl.solve_continuous_are(a, b, c1.T @ c1, r, s=n)
        out[name] = float(np.trace(x @ x0 @ x0.T) / x0.shape[1])
    path = os.path.join(os.path.dirname(__file__), "..", "data", "compleib", "bounds.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main()
    compleib_bounds()
