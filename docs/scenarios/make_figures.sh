#!/usr/bin/env bash
# Regenerates the figures of docs/scenarios/ from real SITL runs (one `companion demo` per
# scenario), and keeps each run's JSON summary next to its figures.
#   docs/scenarios/make_figures.sh [SCENARIO ...]      (default: all of the pages' scenarios)
# Run from anywhere; uses ./dev's .venv python if present, else `python3`. Runs are sequential.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
py="${PYTHON:-$root/.venv/bin/python}"
[ -x "$py" ] || py=python3
scenarios=("$@")
[ ${#scenarios[@]} -gt 0 ] || scenarios=(sym2 asym2 asym3 six track3 faults-freeze faults-corrupt faults-link faults-mode faults-battery)
for s in "${scenarios[@]}"; do
    out="out/docs/$s"
    rm -rf "$out"; mkdir -p "$out"
    extra=()
    case "$s" in faults-*) extra=(--timeout-s 40) ;; esac
    echo "== $s" >&2
    "$py" -m companion demo --headless --json --scenario "$s" --seed 1 --out "$out" "${extra[@]}" \
        > "$out.stdout" 2> "$out.stderr" || true
    dest="docs/scenarios/figures/$s"
    mkdir -p "$dest"
    tail -n 1 "$out.stdout" > "$dest/summary.json"
    for f in mission.png trajectory.png eigenvalue.png activity.png; do
        [ -f "$out/report/$f" ] && cp "$out/report/$f" "$dest/$f"
    done
done
