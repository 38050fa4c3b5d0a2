"""Throughput of a finished pipeline run, from its audit tables and status.

usage: bench_pipeline.py MOGRAS_BIN CONFIG RUN_DIR JOBS   (runs the pipeline, then reports)

Core time of a stage = the sum of its executed tasks' wall times (each task runs on one
worker thread); the engine's own overhead is the rest of WALL_SECONDS x JOBS. Accepted
sequences = the `sequences` metric of the export stage. The projection divides the thesis
scale (14.2k sequences) by the measured rate per core-second and by 16 cores.
"""
import json
import subprocess
import sys
import time

import pyarrow.parquet as pq

MOGRAS_SEQUENCES = 14_200


def main(run, wall, jobs):
    status = json.load(open(f"{run}/status.json"))
    total_core_s = 0.0
    rows = []
    accepted = None
    for st in status["stages"]:
        name = st["name"]
        t = pq.read_table(f"{run}/audit/{name}.parquet").to_pydict()
        core = sum(w for w, e in zip(t["wall_ms"], t["executed"]) if w is not None and e) / 1e3
        total_core_s += core
        rows.append((name, st["kind"], st["executed_last_run"], st["done"] - st["rejected"], core))
        if st["kind"] == "export" and "sequences" in t:
            accepted = t["sequences"][0]
    engine = max(0.0, wall * jobs - total_core_s)
    print(f"run {run}: {wall:.1f} s wall with --jobs {jobs}")
    print(f"{'stage':<14} {'kind':<14} {'executed':>9} {'ok':>6} {'core s':>9} {'share':>7}")
    for name, kind, ex, ok, core in rows:
        print(f"{name:<14} {kind:<14} {ex:>9} {ok:>6} {core:>9.2f} {100 * core / (wall * jobs):>6.1f}%")
    print(f"{'engine+idle':<14} {'':<14} {'':>9} {'':>6} {engine:>9.2f} {100 * engine / (wall * jobs):>6.1f}%")
    if not accepted:
        sys.exit("no export stage with a `sequences` metric in this run")
    rate = accepted / (wall * jobs)
    print(f"accepted sequences: {accepted}; {rate:.3f} per core-second (wall x jobs)")
    proj = MOGRAS_SEQUENCES / (rate * 16)
    print(f"projected MOGRAS scale ({MOGRAS_SEQUENCES} sequences) on 16 cores: {proj / 60:.1f} min (target <= 30 min)")


if __name__ == "__main__":
    binary, config, run, jobs = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    t = time.monotonic()
    subprocess.run([binary, "run", config, "--out", run, "--jobs", str(jobs), "-q"], check=True)
    main(run, time.monotonic() - t, jobs)
