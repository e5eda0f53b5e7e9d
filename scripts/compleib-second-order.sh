#!/usr/bin/env bash
# J_inf designs of the bundled COMPleib systems by bfgs, newton-tr and gauss-newton:
# a finite-horizon design from K = 0, then J_inf from its gain (`synthesize
# --then-infinite`), stationary rule, each phase at most SECONDS, every J_inf design
# certified. Prints a Markdown table (a row per system: J_inf, the J_inf phase's
# iterations and its certificate's relative gradient and verdict per method) and the
# verdict counts; J_inf, iterations and verdicts are deterministic, seconds are this
# machine's.
#
#   bash scripts/compleib-second-order.sh [SECONDS] [FILES...]   (after cargo build --release)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/trajbench
[ -x "$bin" ] || { echo "error: $bin not found: run cargo build --release first" >&2; exit 2; }
seconds=${1:-20}
shift || true
files=("$@")
[ ${#files[@]} -gt 0 ] || files=(problems/compleib/*.toml)
methods="bfgs newton-tr gauss-newton"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for f in "${files[@]}"; do
  name=$(basename "$f" .toml)
  for m in $methods; do
    "$bin" synthesize "$f" --method "$m" --then-infinite --certify --rule stationary \
      --time-limit "$seconds" --out "$work/$name-$m" > /dev/null 2> "$work/$name-$m.err" || true
  done
done
python3 - "$work" "$methods" "${files[@]}" <<'PY'
import json, os, sys
from collections import Counter
work, methods, files = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
head = "| system | " + " | ".join(f"{m}: J_inf | its | rel. gradient | verdict | s" for m in methods) + " |"
print(head)
print("|---|" + "---:|---:|---:|---|---:|" * len(methods))
verdicts = {m: Counter() for m in methods}
iterations = {m: [] for m in methods}
for f in files:
    name = os.path.basename(f)[:-5]
    cells = []
    for m in methods:
        path = os.path.join(work, f"{name}-{m}", "summary.json")
        if not os.path.exists(path):
            err = open(os.path.join(work, f"{name}-{m}.err")).read().strip().splitlines()
            cells.append(f"failed: {err[-1] if err else '?'} | | | | ")
            verdicts[m]["failed"] += 1
            continue
        d = json.load(open(path))
        c = d.get("certificate")
        if d.get("design_cost") != "J_inf" or c is None:
            cells.append("no stabilising gain | | | | ")
            verdicts[m]["no stabilising gain"] += 1
            continue
        verdicts[m][c["verdict"]] += 1
        iterations[m].append(d["iterations"])
        stop = "" if d["termination"] in ("relative_gradient", "gradient_norm") else f" ({d['termination']})"
        cells.append(f"{d['J_inf']:.6e} | {d['iterations']}{stop} | {c['relative_gradient']:.1e} | {c['verdict']} | {d['seconds']:.2f}")
    print(f"| {name} | " + " | ".join(cells) + " |")
print()
for m in methods:
    its = sorted(iterations[m])
    median = its[len(its) // 2] if its else float("nan")
    counts = ", ".join(f"{k} {v}" for k, v in sorted(verdicts[m].items()))
    print(f"- {m}: {counts}; median J_inf-phase iterations {median}")
PY
