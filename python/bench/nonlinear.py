"""Cost of a nonlinear plant written in Python: Nonlinear.evaluate and
Nonlinear.cost_and_gradient of the pendulum of problems/pendulum.toml (f and its
Jacobians in NumPy, RK4, 4 starts x 500 steps) against the same problem's LTI
evaluation (its linearisation, on the Rust kernels), at the LQR gain.

    python python/bench/nonlinear.py [--repeats 20]

Prints the medians, the Python calls per evaluation and the time per call.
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
    ap.add_argument("--repeats", type=int, default=20)
    a = ap.parse_args()
    p = trajbench.Problem.load(ROOT / "problems/pendulum.toml")
    calls = {"f": 0, "jacobians": 0}

    def f(x, u):
        calls["f"] += 1
        return np.array([x[1], 9.81 * np.sin(x[0]) - 0.5 * x[1] + u[0]])

    def jacobians(x, u):
        calls["jacobians"] += 1
        return np.array([[0.0, 1.0], [9.81 * np.cos(x[0]), -0.5]]), np.array([[0.0], [1.0]])

    nl = p.nonlinear(f, jacobians)
    k = p.lqr_gain()

    def median(fn):
        times = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return statistics.median(times)

    for key in calls:
        calls[key] = 0
    nl.evaluate(k)
    per_cost = dict(calls)
    for key in calls:
        calls[key] = 0
    nl.cost_and_gradient(k)
    per_gradient = dict(calls)
    cost = median(lambda: nl.evaluate(k))
    gradient = median(lambda: nl.cost_and_gradient(k))
    lti = median(lambda: p.cost_and_gradient(k))
    print(f"problem {p.name}: nx = {p.nx}, nu = {p.nu}, {len(p.starts)} starts, {p.steps} steps; {a.repeats} calls each")
    n_cost = sum(per_cost.values())
    n_grad = sum(per_gradient.values())
    print(f"python plant, cost only          median {cost * 1e3:8.2f} ms  ({n_cost} Python calls, {cost / n_cost * 1e6:.2f} us each)")
    print(f"python plant, cost and gradient  median {gradient * 1e3:8.2f} ms  ({n_grad} Python calls, {gradient / n_grad * 1e6:.2f} us each)")
    print(f"its LTI linearisation in Rust    median {lti * 1e3:8.2f} ms  (cost and gradient)")


if __name__ == "__main__":
    main()
