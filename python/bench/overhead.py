"""Overhead of the Python package: problem.evaluate(K) from Python against the same
evaluation timed inside Rust (Problem.time_evaluations: the call evaluate makes,
without Python), on Table I (paper-table1.toml, design start 0 by default).

    python python/bench/overhead.py [--repeats 200] [--problem problems/paper-table1.toml]

Prints the medians and their ratio. Interleaves the two in rounds so that a noisy
neighbour slows both alike.
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

import trajbench

ROOT = Path(__file__).resolve().parents[2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default=str(ROOT / "problems/paper-table1.toml"))
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--start", default="0", help="design start (the cargo bench's table1_start0), or `all`")
    a = ap.parse_args()
    p = trajbench.Problem.load(a.problem)
    k = 0.01 * np.random.default_rng(0).standard_normal(p.gain_shape)
    native = p._p
    start = None if a.start == "all" else int(a.start)
    for _ in range(20):  # warm the caches and the workspace pool
        p.evaluate(k, start)
    py, rust = [], []
    per_round = max(1, a.repeats // a.rounds)
    for _ in range(a.rounds):
        for _ in range(per_round):
            t = time.perf_counter()
            p.evaluate(k, start)
            py.append(time.perf_counter() - t)
        rust.extend(native.time_evaluations(k, per_round, start))
    mp, mr = statistics.median(py), statistics.median(rust)
    starts = f"{len(p.starts)} starts" if start is None else f"start {start}"
    print(f"problem {p.name}: nx = {p.nx}, nu = {p.nu}, {starts}, {p.steps} steps; {len(py)} calls each")
    print(f"python  problem.evaluate(K)  median {mp * 1e3:.4f} ms")
    print(f"rust    the same evaluation  median {mr * 1e3:.4f} ms")
    print(f"ratio   {mp / mr:.4f}")


if __name__ == "__main__":
    main()
