#!/usr/bin/env bash
# Runs OpenCV's DeepFlow (and DIS medium) beside `uvtrack flow` on the same inputs, on the same
# machine in the same run, and prints both: the eight Middlebury training pairs (EPE, AAE,
# seconds, summed time and the ratio to DeepFlow), a 1024² UV-map pair of the shipped
# sample (seconds and the ratio), and `uvtrack register` of the shipped sample's five scans
# (wall seconds a scan, everything counted, against DeepFlow's one flow of that pair).
#
#   tools/peer_compare.sh [MIDDLEBURY_DIR]
#
# MIDDLEBURY_DIR defaults to ../shared/data/middlebury, else tests/data/middlebury (two pairs).
# Environment: THREADS (default 2, for both sides), PRESET (passed as `--preset` to `uvtrack flow` and `uvtrack register`),
# REPEAT (each flow is run this many times and the best time kept, default 1; the pairs are
# interleaved, uvtrack then the peers, so load changes hit both), PEER_VENV (the Python venv,
# default target/peer-venv, created with numpy and opencv-contrib-python-headless from PyPI
# when missing), UVTRACK (a uvtrack binary; default: cargo build --release and use it).
#
# Times are the flow computation alone on both sides (image decoding excluded): `uvtrack flow
# --json` reports its estimate's seconds, tools/peer_flow.py times OpenCV's calc(). The machine
# is shared: the load average is printed before and after; compare ratios from one run only.
set -euo pipefail
cd "$(dirname "$0")/.."
THREADS="${THREADS:-2}"
REPEAT="${REPEAT:-1}"
PRESET="${PRESET:-}"
VENV="${PEER_VENV:-target/peer-venv}"
DATA="${1:-}"
if [ -z "$DATA" ]; then
    if [ -d ../shared/data/middlebury ]; then DATA=../shared/data/middlebury; else DATA=tests/data/middlebury; fi
fi
[ -d "$DATA" ] || { echo "peer_compare: $DATA is not a directory" >&2; exit 2; }

# the venv (PY) and the binary (UVTRACK)
# shellcheck source=tools/peer_env.sh
. tools/peer_env.sh
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
PRESET_ARGS=()
[ -n "$PRESET" ] && PRESET_ARGS=(--preset "$PRESET")

echo "machine: $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores; threads per flow: $THREADS"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"

# uvtrack on one pair: best of REPEAT runs; prints a JSON object like peer_flow.py's
uvt() {
    local from="$1" to="$2" gt="${3:-}" best="" s
    for _ in $(seq "$REPEAT"); do
        s=$("$UVTRACK" --quiet --threads "$THREADS" flow "$from" "$to" -o "$TMP/u.flo" "${PRESET_ARGS[@]}" --json |
            "$PY" -c 'import json,sys; print(json.load(sys.stdin)["seconds"])')
        if [ -z "$best" ] || "$PY" -c "import sys; sys.exit(0 if $s < $best else 1)"; then best=$s; fi
    done
    if [ -n "$gt" ]; then
        "$UVTRACK" flow-eval "$TMP/u.flo" "$gt" --json |
            "$PY" -c "import json,sys; e=json.load(sys.stdin); print(json.dumps({'method':'uvtrack','seconds':$best,'epe':e['epe'],'aae':e['aae']}))"
    else
        echo "{\"method\": \"uvtrack\", \"seconds\": $best}"
    fi
}

: >"$TMP/rows.jsonl"
for d in "$DATA"/*/; do
    seq_name=$(basename "$d")
    [ -f "$d/frame10.png" ] && [ -f "$d/frame11.png" ] && [ -f "$d/flow10.flo" ] || continue
    for m in uvtrack deepflow dis-medium; do
        if [ "$m" = uvtrack ]; then
            r=$(uvt "$d/frame10.png" "$d/frame11.png" "$d/flow10.flo")
        else
            r=$("$PY" tools/peer_flow.py "$m" "$d/frame10.png" "$d/frame11.png" "$d/flow10.flo" --threads "$THREADS" --repeat "$REPEAT")
        fi
        echo "$r" | "$PY" -c "import json,sys; r=json.load(sys.stdin); r['pair']='$seq_name'; r['method']='$m'; print(json.dumps(r))" >>"$TMP/rows.jsonl"
    done
done
A=meshes/sample/neutral.jpg
B=meshes/sample/scan_01.jpg
for m in uvtrack deepflow dis-medium; do
    if [ "$m" = uvtrack ]; then r=$(uvt "$A" "$B"); else
        r=$("$PY" tools/peer_flow.py "$m" "$A" "$B" --threads "$THREADS" --repeat "$REPEAT"); fi
    echo "$r" | "$PY" -c "import json,sys; r=json.load(sys.stdin); r['pair']='uvmap-1024'; r['method']='$m'; print(json.dumps(r))" >>"$TMP/rows.jsonl"
done
# the whole registration: `uvtrack register` of the shipped sample's five scans, wall time
# per scan with everything counted (loading, the reference's preparation, every stage,
# writing the outputs and the report), best of REPEAT runs
REG_SCANS=(meshes/sample/scan_0*.obj meshes/sample/scan_0*.glb)
best=""
for _ in $(seq "$REPEAT"); do
    rm -rf "$TMP/reg"
    t0=$("$PY" -c 'import time; print(time.time())')
    "$UVTRACK" --quiet --threads "$THREADS" register "${PRESET_ARGS[@]}" \
        --reference meshes/sample/neutral.obj --out "$TMP/reg" "${REG_SCANS[@]}"
    s=$("$PY" -c "import time; print((time.time() - $t0) / ${#REG_SCANS[@]})")
    if [ -z "$best" ] || "$PY" -c "import sys; sys.exit(0 if $s < $best else 1)"; then best=$s; fi
done
echo "{\"pair\": \"register\", \"method\": \"uvtrack\", \"seconds\": $best}" >>"$TMP/rows.jsonl"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"

"$PY" - "$TMP/rows.jsonl" "${PRESET:-default}" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
methods = ["uvtrack", "deepflow", "dis-medium"]
label = {"uvtrack": f"uvtrack ({sys.argv[2]})", "deepflow": "DeepFlow", "dis-medium": "DIS medium"}
pairs = [p for p in dict.fromkeys(r["pair"] for r in rows) if p not in ("uvmap-1024", "register")]
get = {(r["pair"], r["method"]): r for r in rows}
print()
print("| pair | " + " | ".join(f"{label[m]} EPE / s" for m in methods) + " |")
print("|---|" + "---|" * len(methods))
for p in pairs:
    print(f"| {p} | " + " | ".join(f"{get[p, m]['epe']:.3f} / {get[p, m]['seconds']:.2f}" for m in methods) + " |")
mean = {m: sum(get[p, m]["epe"] for p in pairs) / len(pairs) for m in methods}
total = {m: sum(get[p, m]["seconds"] for p in pairs) for m in methods}
print(f"| mean EPE / summed s | " + " | ".join(f"**{mean[m]:.3f}** / **{total[m]:.2f}**" for m in methods) + " |")
print()
print(f"Middlebury: uvtrack / DeepFlow time {total['uvtrack'] / total['deepflow']:.2f}x, "
      f"EPE {mean['uvtrack']:.3f} vs {mean['deepflow']:.3f}")
u = {m: get["uvmap-1024", m]["seconds"] for m in methods}
print(f"1024² UV maps (neutral.jpg -> scan_01.jpg): uvtrack {u['uvtrack']:.2f} s, DeepFlow "
      f"{u['deepflow']:.2f} s, DIS medium {u['dis-medium']:.2f} s; uvtrack / DeepFlow "
      f"{u['uvtrack'] / u['deepflow']:.2f}x")
r = get["register", "uvtrack"]["seconds"]
print(f"uvtrack register of the shipped sample (5 scans, everything counted): {r:.2f} s a scan; "
      f"against DeepFlow's one 1024² flow {r / u['deepflow']:.2f}x")
EOF
