#!/usr/bin/env python3
"""Register a scan sequence across a Dask cluster and build a morphable model of the results.

Each scan is one task (direct mode: every scan is registered to the reference on its own),
run by ``uvtrack.register`` on whichever worker the scheduler picks; the client gathers the
registered vertices and builds a shape model from them.

On this machine (a LocalCluster of worker processes)::

    python examples/python/dask_register.py meshes/sample/neutral.obj \\
        meshes/sample/scan_*.obj meshes/sample/scan_*.glb --workers 2 --out out/dask

On a cluster, pass the address of its scheduler (``--scheduler tcp://HOST:8786``), or call
:func:`register_on_cluster` with a ``Client`` of a dask-jobqueue (Slurm) or Dask Kubernetes
cluster (see the README). The workers need uvtrack installed and the files at the same paths
(a shared file system).

With ``--out DIR`` each scan's outputs (the files of ``uvtrack register``) go to
``DIR/<scan>/`` (one folder per task, so that no two tasks write the same report), the
gathered report to ``DIR/report.json`` and the model to ``DIR/model.npz``.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import uvtrack


def _register_one(scan, reference, out, threads, options):
    """One task: register `scan` on this worker. Returns the Registration and the worker."""
    from distributed import get_worker

    folder = None if out is None else os.path.join(out, Path(scan).stem)
    t = time.perf_counter()
    reg = uvtrack.register(
        reference, [scan], out=folder, mode="direct", progress=False, threads=threads, **options
    )[0]
    return reg, get_worker().address, time.perf_counter() - t


def register_on_cluster(client, reference, scans, out=None, threads=None, **options):
    """Registers `scans` to `reference` on the cluster of `client`, one task per scan.

    `threads` is the thread count of each task (default: all cores of its worker); give
    the cores per worker divided by the worker's task slots. `options` are those of
    ``uvtrack.register``. Returns ``(registrations, workers, seconds)`` in scan order:
    the Registration of each scan, the worker that ran it and its time on the worker.
    """
    reference = os.path.abspath(os.fspath(reference))
    scans = [os.path.abspath(os.fspath(s)) for s in scans]
    names = [Path(s).stem for s in scans]
    if len(set(names)) != len(names):
        raise ValueError("two scans share an output name (file stem): rename one")
    if out is not None:
        out = os.path.abspath(os.fspath(out))
        os.makedirs(out, exist_ok=True)
    futures = client.map(
        _register_one,
        scans,
        reference=reference,
        out=out,
        threads=threads,
        options=options,
        key=[f"register-{n}" for n in names],
    )
    results = client.gather(futures)
    return [r[0] for r in results], [r[1] for r in results], [r[2] for r in results]


def build(registrations, components=None):
    """A shape model of the registrations that succeeded (None if fewer than two)."""
    ok = [r for r in registrations if r.status == "ok"]
    if len(ok) < 2:
        return None
    return uvtrack.build_model([r.vertices for r in ok], faces=ok[0].faces, components=components)


def _write_atomic(path, text):
    """Writes `text` to `path` through a temporary file and a rename."""
    tmp = Path(path).with_name(f".{Path(path).name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("reference", help="the reference scan (OBJ, glTF or GLB with a texture)")
    p.add_argument("scans", nargs="+", help="the scans, in sequence order")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    p.add_argument("--threads", type=int, help="threads per task (default: cores / workers locally)")
    p.add_argument("--out", help="folder for the outputs (default: none written)")
    p.add_argument("--resolution", type=int, help="UV map width (default: the reference texture's)")
    p.add_argument("--components", type=int, help="model modes to keep (default: 98 %% of the variance)")
    p.add_argument("--json", help="write a summary (times, workers, model) to this file")
    a = p.parse_args(argv)

    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    if a.scheduler:
        cluster = None
        client = Client(a.scheduler)
        threads = a.threads
    else:
        if a.workers < 1:
            p.error("--workers must be at least 1")
        cluster = LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        threads = a.threads or max(1, (os.cpu_count() or 1) // a.workers)
    try:
        n_workers = len(client.scheduler_info()["workers"]) if a.scheduler else a.workers
        client.wait_for_workers(n_workers)
        started = time.perf_counter() - t0
        options = {} if a.resolution is None else {"resolution": a.resolution}
        t1 = time.perf_counter()
        regs, workers, seconds = register_on_cluster(client, a.reference, a.scans, out=a.out, threads=threads, **options)
        wall = time.perf_counter() - t1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    for r, w, s in zip(regs, workers, seconds):
        line = f"{r.name}: {r.status} on {w} in {s:.2f} s"
        print(line if r.status == "ok" else f"{line}: {r.error}", file=sys.stderr)
    model = build(regs, a.components)
    failed = sum(r.status != "ok" for r in regs)
    print(
        f"{len(regs) - failed} of {len(regs)} scans registered in {wall:.1f} s on {n_workers} workers "
        f"({threads or 'all'} threads per task; cluster start {started:.1f} s)",
        file=sys.stderr,
    )
    if model is not None:
        print(
            f"model: {len(model.mean)} vertices, {len(model.stddev)} modes explaining "
            f"{100 * model.explained.sum():.1f} % of the variance",
            file=sys.stderr,
        )
    if a.out:
        report = {
            "run": {"reference": a.reference, "mode": "direct", "workers": n_workers, "seconds": wall},
            "scans": [r.report for r in regs],
        }
        _write_atomic(Path(a.out, "report.json"), json.dumps(report, indent=2))
        if model is not None:
            model.save(Path(a.out, "model.npz"))
    if a.json:
        summary = {
            "workers": n_workers,
            "threads_per_task": threads,
            "cluster_start_seconds": started,
            "seconds": wall,
            "scans": [
                {"name": r.name, "status": r.status, "error": r.error, "worker": w, "seconds": s}
                for r, w, s in zip(regs, workers, seconds)
            ],
            "model": None
            if model is None
            else {
                "components": int(len(model.stddev)),
                "explained": model.explained.tolist(),
                "stddev": model.stddev.astype(np.float64).tolist(),
            },
        }
        _write_atomic(a.json, json.dumps(summary, indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
