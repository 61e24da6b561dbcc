#!/usr/bin/env bash
# Regenerates the figures of docs/scenarios/ from real SITL runs (one `companion demo` per
# entry), and keeps each run's JSON summary next to its figures.
#   docs/scenarios/make_figures.sh [NAME ...]      (default: every entry below)
# Run from anywhere; uses ./dev's .venv python if present (or $PYTHON). Runs are sequential.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
py="${PYTHON:-$root/.venv/bin/python}"
[ -x "$py" ] || py=python3
corrupt='corrupt_frames:60@2{"probability": 0.5, "modes": ["noise_rows", "shift_rows", "swap_channels", "truncate_jpeg"]}'
declare -A args=(
    [sym2]="--scenario sym2"
    [asym2]="--scenario asym2"
    [asym3]="--scenario asym3"
    [six]="--scenario six"
    [track3]="--scenario track3"
    [fault-freeze]="--scenario sym2 --timeout-s 30 --fault camera_freeze:3@6"
    [fault-corrupt]="--scenario sym2 --timeout-s 60"
    [fault-link]="--scenario sym2 --timeout-s 30 --fault link_loss:2@6"
    [fault-mode]="--scenario sym2 --timeout-s 30 --fault mode_switch@6"
    [fault-battery]="--scenario sym2 --timeout-s 40 --fault low_battery@6"
)
names=("$@")
[ ${#names[@]} -gt 0 ] || names=(sym2 asym2 asym3 six track3 fault-freeze fault-corrupt fault-link fault-mode fault-battery)
for name in "${names[@]}"; do
    out="out/docs/$name"
    rm -rf "$out"; mkdir -p "$out"
    read -r -a a <<< "${args[$name]}"
    [ "$name" = fault-corrupt ] && a+=(--fault "$corrupt")
    echo "== $name: companion demo --headless --json --seed 1 ${a[*]}" >&2
    "$py" -m companion demo --headless --json --seed 1 --out "$out" "${a[@]}" \
        > "$out.stdout" 2> "$out.stderr"
    dest="docs/scenarios/figures/$name"
    mkdir -p "$dest"
    tail -n 1 "$out.stdout" > "$dest/summary.json"
    for f in mission.png trajectory.png eigenvalue.png activity.png; do
        [ -f "$out/report/$f" ] && cp "$out/report/$f" "$dest/$f"
    done
done
