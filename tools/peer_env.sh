# Sourced (from the repository root) by tools/peer_compare.sh and tools/scaling.sh: sets PY
# to the Python of the venv $VENV, created with numpy and opencv-contrib-python-headless
# from PyPI when missing or without OpenCV's contrib modules, and UVTRACK to a uvtrack
# binary (cargo build --release when it is unset).
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import cv2, numpy; cv2.optflow' 2>/dev/null; then
    echo "creating the peer venv in $VENV (numpy, opencv-contrib-python-headless)" >&2
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q numpy opencv-contrib-python-headless
fi
PY="$VENV/bin/python"
if [ -z "${UVTRACK:-}" ]; then
    cargo build --release --quiet --bin uvtrack
    UVTRACK=target/release/uvtrack
fi
