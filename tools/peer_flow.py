#!/usr/bin/env python3
"""OpenCV peer flows (DeepFlow, DIS) on image pairs, timed like `uvtrack flow`.

Usage: peer_flow.py METHOD FROM TO [GT.flo] [--threads N] [--repeat K]

METHOD is deepflow, dis-ultrafast, dis-fast or dis-medium. Prints one JSON object:
method, width, height, seconds (the flow computation only, best of K runs; image loading
and the grey conversion are outside the timing, as in `uvtrack flow`), and with a ground
truth also epe and aae over its known pixels (components above 1e9 are unknown, as in
the Middlebury .flo format). Needs numpy and opencv-contrib-python(-headless); the
comparison script tools/peer_compare.sh creates a venv with them.
"""

import json
import sys
import time

import cv2
import numpy as np

FLO_MAGIC = 202021.25
UNKNOWN = 1e9


def read_flo(path):
    with open(path, "rb") as f:
        magic = np.frombuffer(f.read(4), np.float32)
        if magic.size != 1 or magic[0] != FLO_MAGIC:
            raise SystemExit(f"{path}: not a .flo file (wrong magic number)")
        w, h = np.frombuffer(f.read(8), np.int32)
        data = np.frombuffer(f.read(), np.float32)
    if data.size != 2 * w * h:
        raise SystemExit(f"{path}: header says {w}x{h}, data has {data.size} floats")
    return data.reshape(h, w, 2)


def errors(est, gt):
    known = (np.abs(gt[..., 0]) <= UNKNOWN) & (np.abs(gt[..., 1]) <= UNKNOWN)
    known &= np.isfinite(gt).all(axis=2)
    e = est[known].astype(np.float64)
    g = gt[known].astype(np.float64)
    epe = np.sqrt(((e - g) ** 2).sum(axis=1)).mean()
    num = (e * g).sum(axis=1) + 1.0
    den = np.sqrt(((e**2).sum(axis=1) + 1.0) * ((g**2).sum(axis=1) + 1.0))
    aae = np.degrees(np.arccos(np.clip(num / den, -1.0, 1.0))).mean()
    return float(epe), float(aae), int(known.sum())


def make(method):
    if method == "deepflow":
        return cv2.optflow.createOptFlow_DeepFlow()
    presets = {
        "dis-ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
        "dis-fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "dis-medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    }
    if method not in presets:
        raise SystemExit(f"unknown method {method} (deepflow, {', '.join(presets)})")
    return cv2.DISOpticalFlow_create(presets[method])


def main(argv):
    threads, repeat, pos = 2, 1, []
    it = iter(argv)
    for a in it:
        if a == "--threads":
            threads = int(next(it))
        elif a == "--repeat":
            repeat = int(next(it))
        else:
            pos.append(a)
    if len(pos) not in (3, 4):
        raise SystemExit(__doc__)
    method, src, dst = pos[:3]
    cv2.setNumThreads(threads)
    grey = []
    for p in (src, dst):
        img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SystemExit(f"{p}: cannot read the image")
        grey.append(img)
    if grey[0].shape != grey[1].shape:
        raise SystemExit(f"image sizes differ: {src} {grey[0].shape}, {dst} {grey[1].shape}")
    best, flow = None, None
    for _ in range(max(1, repeat)):
        algo = make(method)
        t = time.perf_counter()
        flow = algo.calc(grey[0], grey[1], None)
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    out = {
        "method": method,
        "width": grey[0].shape[1],
        "height": grey[0].shape[0],
        "threads": threads,
        "seconds": best,
    }
    if len(pos) == 4:
        out["epe"], out["aae"], out["pixels"] = errors(flow, read_flo(pos[3]))
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
