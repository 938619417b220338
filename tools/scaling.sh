#!/usr/bin/env bash
# Registration time and peak memory against the texture size: the shipped sample's neutral
# and scan_01, their textures resampled to each size (OpenCV, area down and cubic up, JPEG
# quality 95; at the textures' own size, 1024², the files themselves), one scan registered
# at each size by `uvtrack register --no-confidence --truth`; prints a Markdown table of
# wall seconds, peak resident memory (the process's maximum RSS) and the visible-vertex
# error against the sample's ground truth.
#
#   tools/scaling.sh [SIZE ...]        (default: 512 1024 2048 4096)
#
# Environment: UVTRACK (a uvtrack binary; default: cargo build --release and use it),
# THREADS (default 2), PEER_VENV (the Python venv with numpy and OpenCV, shared with
# tools/peer_compare.sh; default target/peer-venv, created from PyPI when missing),
# OUT (where the resampled inputs and the outputs go; default target/scaling), EXTRA
# (more `register` arguments, e.g. "--preset fast").
set -euo pipefail
cd "$(dirname "$0")/.."
THREADS="${THREADS:-2}"
VENV="${PEER_VENV:-target/peer-venv}"
OUT="${OUT:-target/scaling}"
read -r -a EXTRA_ARGS <<<"${EXTRA:-}"
SIZES=("$@")
[ ${#SIZES[@]} -gt 0 ] || SIZES=(512 1024 2048 4096)
for s in "${SIZES[@]}"; do
    [[ "$s" =~ ^[0-9]+$ ]] && [ "$s" -ge 16 ] || { echo "scaling: size $s is not a whole number of at least 16" >&2; exit 2; }
done
# the venv (PY) and the binary (UVTRACK)
# shellcheck source=tools/peer_env.sh
. tools/peer_env.sh
SRC=meshes/sample
echo "machine: $(lscpu | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores; threads: $THREADS; $("$UVTRACK" --version)"
echo
echo "| texture | wall s | peak memory | visible mean / p95 (mm) |"
echo "|---|---|---|---|"
for s in "${SIZES[@]}"; do
    d="$OUT/$s"
    mkdir -p "$d"
    for m in neutral scan_01; do
        cp "$SRC/$m.obj" "$SRC/$m.mtl" "$d/"
        "$PY" - "$SRC/$m.jpg" "$d/$m.jpg" "$s" <<'EOF'
import shutil, sys, cv2
src, dst, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
img = cv2.imread(src, cv2.IMREAD_COLOR)
if img is None:
    sys.exit(f"scaling: cannot read {src}")
if img.shape[:2] == (n, n):
    shutil.copyfile(src, dst)  # the texture's own size: not re-encoded
    sys.exit(0)
interp = cv2.INTER_AREA if n < max(img.shape[:2]) else cv2.INTER_CUBIC
cv2.imwrite(dst, cv2.resize(img, (n, n), interpolation=interp), [cv2.IMWRITE_JPEG_QUALITY, 95])
EOF
    done
    rm -rf "$d/out"
    # wall time and the child's peak RSS from one Python parent (no /usr/bin/time needed)
    "$PY" - "$s" "$UVTRACK" "$THREADS" "$d" "$SRC/truth.json" "${EXTRA_ARGS[@]}" <<'EOF'
import json, resource, subprocess, sys, time
size, exe, threads, d, truth, extra = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5], sys.argv[6:]
cmd = [exe, "--quiet", "--threads", threads, "register", "--no-confidence", "--truth", truth,
       *extra, "--reference", f"{d}/neutral.obj", f"{d}/scan_01.obj", "--out", f"{d}/out"]
t0 = time.perf_counter()
r = subprocess.run(cmd, capture_output=True, text=True)
wall = time.perf_counter() - t0
if r.returncode != 0:
    sys.exit(f"scaling: {size}²: uvtrack failed ({r.returncode}): {r.stderr.strip()}")
peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
t = json.load(open(f"{d}/out/report.json"))["run"].get("truth")
err = f"{t['visible_mean']:.3f} / {t['visible_p95']:.3f}" if t else "–"
print(f"| {size}² | {wall:.2f} | {peak_kb / 1024:.0f} MB | {err} |")
EOF
done
