"""Summarises the grasp stage's audit table of a run directory: acceptance, the grasp-frame
quality of accepted grasps against the thesis's best row of table 4.3, and the synthesis time;
then the coverage per object: walks aligned (walk_align accepted) -> grasped -> infilled ->
accepted by pen_filter, the share of aligned walks accepted against the 30 % target, and why
the rest stopped (the first stage that rejected each walk, its reason up to the first colon).

usage: grasp_stats.py RUN_DIR [STAGE]   (STAGE defaults to `grasps`)
Definitions are the grasp stage's (stages/grasp/src/synth.rs): penetration as % of body
vertices (scene: in occupied voxels; object: negative signed distance) or of foot vertices
(floor: more than 1 cm below the floor); fingertip contacts within 5 mm of the object.
"""
import collections
import statistics
import sys

import pyarrow.parquet as pq


def main(run, stage="grasps"):
    t = pq.read_table(f"{run}/audit/{stage}.parquet").to_pylist()
    ok = [r for r in t if r["outcome"] == "ok"]
    print(f"grasp stage `{stage}` in {run}: {len(ok)} of {len(t)} accepted")
    per_object = collections.defaultdict(collections.Counter)
    for r in t:
        per_object[r["item"].split("/")[1]][r["outcome"]] += 1
    print("per object (ok/rejected): " + ", ".join(f"{o} {c['ok']}/{c['rejected']}" for o, c in sorted(per_object.items())))
    if ok:
        print(f"{'metric (accepted grasps)':<28} {'median':>8} {'mean':>8} {'max':>8}  target (thesis best row)")
        for k, target in [("scene_penetration_pct", "<= 2 %"), ("object_penetration_pct", "<= 1.5 %"), ("floor_penetration_pct", "<= 0.03 %"), ("fingertip_contacts", ">= 3 with the thumb (and palm for power)")]:
            v = [float(r[k]) for r in ok]
            print(f"{k:<28} {statistics.median(v):>8.3f} {statistics.mean(v):>8.3f} {max(v):>8.3f}  {target}")
        palm = sum(1 for r in ok if r["palm_contact"])
        tips = sum(1 for r in ok if r["fingertip_contacts"] >= 3)
        print(f"palm in contact: {palm} of {len(ok)}; >= 3 fingertips: {tips} of {len(ok)}; both: {sum(1 for r in ok if r['palm_contact'] and r['fingertip_contacts'] >= 3)}")
    ms = sorted(r["wall_ms"] for r in t if r["wall_ms"] is not None)
    if ms:
        acc = sorted(r["wall_ms"] for r in ok)
        print(f"task wall time per grasp (ms): median {statistics.median(ms):.0f} over all {len(ms)}, "
              f"median {statistics.median(acc) if acc else float('nan'):.0f} over accepted, max {ms[-1]:.0f} (target: median <= 500 ms, one core)")
    reasons = collections.Counter((r["reason"] or "").split(":")[0] for r in t if r["outcome"] == "rejected")
    for reason, n in reasons.most_common():
        print(f"rejected {n}: {reason}")
    coverage(run)


def coverage(run, stages=(("walks", "aligned"), ("grasps", "grasped"), ("infill", "infilled"), ("filter", "accepted"))):
    import os

    tables = {}
    for stage, _ in stages:
        path = f"{run}/audit/{stage}.parquet"
        if not os.path.exists(path):
            return  # not a MOGRAS pipeline run
        tables[stage] = {r["item"]: r for r in pq.read_table(path).to_pylist()}
    counts = collections.defaultdict(collections.Counter)
    why = collections.defaultdict(collections.Counter)
    for item, r in tables["walks"].items():
        if r["outcome"] != "ok":
            continue
        obj = item.split("/")[1]
        for stage, label in stages:
            row = tables[stage].get(item)
            if row is None or row["outcome"] != "ok":
                outcome = "not run" if row is None else row["outcome"]
                reason = (row["reason"] or "") if row else ""
                if " = " in reason:  # measures over thresholds: their names, not their values
                    reason = " + ".join(part.split(" = ")[0] for part in reason.split(", ") if " = " in part)
                why[obj][f"{stage} {outcome}: {reason.split(':')[0][:90]}"] += 1
                break
            counts[obj][label] += 1
    print(f"coverage per object in {run} (target: accepted >= 30 % of aligned walks)")
    print(f"{'object':<16} {'aligned':>8} {'grasped':>8} {'infilled':>9} {'accepted':>9} {'share':>7}")
    total = collections.Counter()
    for obj in sorted(counts):
        c = counts[obj]
        total.update(c)
        share = 100.0 * c["accepted"] / c["aligned"] if c["aligned"] else float("nan")
        flag = "" if share >= 30 else "  below target"
        print(f"{obj:<16} {c['aligned']:>8} {c['grasped']:>8} {c['infilled']:>9} {c['accepted']:>9} {share:>6.0f}%{flag}")
        for reason, n in why[obj].most_common(3):
            print(f"    {n} x {reason}")
    if total["aligned"]:
        print(f"{'all':<16} {total['aligned']:>8} {total['grasped']:>8} {total['infilled']:>9} {total['accepted']:>9} "
              f"{100.0 * total['accepted'] / total['aligned']:>6.0f}%")


if __name__ == "__main__":
    main(*sys.argv[1:])
