#!/usr/bin/env bash
# How IV-C's newton-tr design from K = 0 (to 1e-6 of the first gradient, the issue-13
# bar) depends on two constants of the method: the first trust radius and the CG cap,
# set through the problem file's [solver.newton_tr] table. Prints a Markdown table;
# iterations, products and J are deterministic, seconds are this machine's.
#
#   bash scripts/ivc-sensitivity.sh [RADII] [CAPS]     (after cargo build --release)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/trajbench
[ -x "$bin" ] || { echo "error: $bin not found: run cargo build --release first" >&2; exit 2; }
radii=${1:-"0.05 0.1 0.2"}
caps=${2:-"150 200 250"}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "| first_radius | max_cg | iterations | Hessian-vector products | J | seconds |"
echo "|---:|---:|---:|---:|---:|---:|"
for r in $radii; do
  for c in $caps; do
    file="$work/ivc-$r-$c.toml"
    { cat problems/paper-openloop.toml; printf '\n[solver.newton_tr]\nfirst_radius = %s\nmax_cg = %s\n' "$r" "$c"; } > "$file"
    "$bin" synthesize "$file" --method newton-tr --rule stationary --tol 1e-9 --gradient-tol 0.0275 \
      --max-iter 5000 --out "$work/run-$r-$c" > /dev/null
    python3 - "$work/run-$r-$c/summary.json" "$r" "$c" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
stop = "" if d["termination"] == "gradient_norm" else f" ({d['termination']})"
print(f"| {sys.argv[2]} | {sys.argv[3]} | {d['iterations']}{stop} | {d['hessian_products']} | {d['J']:.6f} | {d['seconds']:.1f} |")
PY
  done
done
