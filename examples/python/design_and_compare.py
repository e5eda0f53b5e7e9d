"""Design static gains from Python and set them beside the optimised open loop.

    pip install ./python            # once, from the repository root
    python examples/python/design_and_compare.py [--out runs/python-example]

1. A COMPleib system (HE1, a helicopter, static output feedback): a finite-horizon
   design continued on the infinite-horizon cost J_inf, against the full-state LQR
   value that bounds every static output-feedback J_inf from below.
2. The paper's IV-C problem (three robots carrying an object): the bfgs gain against
   the open-loop input optimised by transcription, on the same start.

Plots the trajectories with matplotlib when it is installed (skipped otherwise).
"""

import argparse
from pathlib import Path

import numpy as np

import trajbench

ROOT = Path(__file__).resolve().parents[2]


def compleib(out: Path):
    p = trajbench.Problem.load(ROOT / "problems/compleib/HE1.toml")
    print(f"{p.name}: {p.description}")
    d = p.synthesize(method="bfgs", then_infinite=True, max_iter=2000)
    print(f"  K = {np.array2string(d.K, precision=4)}")
    print(f"  J_h = {d.J:.6g}, J_inf = {d.J_inf:.6g} after {d.iterations} iterations ({d.termination})")
    print(f"  closed loop: max Re eig(A - B K C) = {d.closed_loop['continuous_abscissa']:.4g}")
    return p, d


def paper(out: Path):
    p = trajbench.Problem.load(ROOT / "problems/paper-openloop.toml")
    print(f"{p.name}: {p.description}")
    fb = p.synthesize(method="bfgs", init="lqr", tol=1e-12, rule="rel", max_iter=3000)
    ol = p.openloop(method="transcription")
    print(f"  static feedback (bfgs from lqr): J = {fb.J:.6f}, {fb.iterations} iterations")
    print(f"  open loop (transcription):       J = {ol.J:.6f}")
    print(f"  the static gain pays {100 * (fb.J / ol.J - 1):.2f} % over the open loop on its start")
    return p, fb, ol


def plot(he1, team, out: Path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no plots")
        return
    out.mkdir(parents=True, exist_ok=True)
    p, d = he1
    x, _ = p.simulate(d.K, start=0)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(p.times(), x)
    ax.set(xlabel="t [s]", ylabel="state", title=f"{p.name}: closed loop from start 0")
    fig.tight_layout()
    fig.savefig(out / "he1.png", dpi=120)
    p, fb, ol = team
    x_fb, _ = p.simulate(fb.K, start=0)
    fig, ax = plt.subplots(figsize=(5, 5))
    for r in range(3):  # robot r's state: desired position, position, velocity (3 each)
        px, py = 9 * r + 3, 9 * r + 4
        ax.plot(x_fb[:, px], x_fb[:, py], "-", color=f"C{r}", label=f"robot {r}: feedback")
        ax.plot(ol.states[:, px], ol.states[:, py], "--", color=f"C{r}", label=f"robot {r}: open loop")
    ax.set(xlabel="x", ylabel="y", title="IV-C: static feedback against open loop", aspect="equal")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(out / "paper-openloop.png", dpi=120)
    print(f"wrote {out}/he1.png and {out}/paper-openloop.png")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="runs/python-example")
    out = Path(ap.parse_args().out)
    he1 = compleib(out)
    team = paper(out)
    plot(he1, team, out)


if __name__ == "__main__":
    main()
