"""Prints per-item wall times of stages from a run directory's audit tables.

usage: stage_times.py RUN_DIR STAGE [STAGE ...]
The times are the stages' own (wall_ms of each executed task, as the engine measured it).
"""
import sys
import statistics

import pyarrow.parquet as pq


def main(run, stages):
    print(f"run directory {run}; wall time per item (ms) of each stage's own work")
    print(f"{'stage':<14} {'items':>6} {'ok':>5} {'median':>9} {'p90':>9} {'max':>9}")
    for s in stages:
        t = pq.read_table(f"{run}/audit/{s}.parquet").to_pydict()
        ms = sorted(w for w in t["wall_ms"] if w is not None)
        ok = sum(1 for o in t["outcome"] if o == "ok")
        if not ms:
            print(f"{s:<14} {len(t['item']):>6} {ok:>5} {'-':>9}")
            continue
        p90 = ms[min(len(ms) - 1, int(0.9 * len(ms)))]
        print(f"{s:<14} {len(ms):>6} {ok:>5} {statistics.median(ms):>9.1f} {p90:>9.1f} {ms[-1]:>9.1f}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
