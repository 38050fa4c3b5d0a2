#!/usr/bin/env python3
"""MeshLab's quadric edge collapse on the decimation benchmark's meshes.

Called by `cargo run --profile fast -p mogras-decimate --example bench_decimate` (which then
measures the outputs with the same metrics code as every other method), or by hand:

    python3 tools/bench_meshlab.py --out DIR [--runs 5] [--ratios 0.1,0.01] MESH.obj ...

For each mesh and ratio it times `meshing_decimation_quadric_edge_collapse` alone (the mesh is
loaded fresh before every run, outside the timed part; median of --runs, --big-runs for
meshes of --big-faces or more), saves the last
result as DIR/<mesh>_<ratio>.ply and writes DIR/meshlab.csv with the columns
`mesh,ratio,input_faces,output_faces,time_ms,path,settings`.

Exit status 2 with a message when pymeshlab is not installed (`pip install pymeshlab`).
"""

import argparse
import csv
import os
import statistics
import sys
import time

# The filter's options as most papers run it: boundary and normal preservation, topology
# kept, optimal placement; the quality threshold and boundary weight are MeshLab's defaults.
SETTINGS = dict(
    preserveboundary=True,
    boundaryweight=1.0,
    preservenormal=True,
    preservetopology=True,
    optimalplacement=True,
    planarquadric=False,
    qualitythr=0.3,
    autoclean=True,
)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--big-faces", type=int, default=300_000, help="meshes with at least this many faces get --big-runs")
    ap.add_argument("--big-runs", type=int, default=1)
    ap.add_argument("--ratios", default="0.1,0.01")
    ap.add_argument("meshes", nargs="+")
    args = ap.parse_args()
    try:
        import pymeshlab
    except ImportError:
        print("bench_meshlab: pymeshlab is not installed (pip install pymeshlab); skipping MeshLab", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    ratios = [float(r) for r in args.ratios.split(",") if r]
    settings_text = " ".join(f"{k}={v}" for k, v in SETTINGS.items())
    rows = []
    for path in args.meshes:
        name = os.path.splitext(os.path.basename(path))[0]
        probe = pymeshlab.MeshSet()
        probe.load_new_mesh(path)
        input_faces = probe.current_mesh().face_number()
        for ratio in ratios:
            target = max(1, round(ratio * input_faces))
            times = []
            ms = None
            runs = args.big_runs if input_faces >= args.big_faces else args.runs
            for _ in range(max(1, runs)):
                ms = pymeshlab.MeshSet()
                ms.load_new_mesh(path)
                t0 = time.perf_counter()
                ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, **SETTINGS)
                times.append((time.perf_counter() - t0) * 1e3)
            out = os.path.join(args.out, f"{name}_{ratio:g}.ply")
            ms.save_current_mesh(out, save_vertex_color=False, save_wedge_texcoord=False, save_vertex_normal=False)
            rows.append(
                dict(
                    mesh=name,
                    ratio=ratio,
                    input_faces=input_faces,
                    output_faces=ms.current_mesh().face_number(),
                    time_ms=f"{statistics.median(times):.3f}",
                    path=os.path.abspath(out),
                    settings=settings_text,
                )
            )
            print(f"meshlab {name} {ratio:g}: {input_faces} -> {rows[-1]['output_faces']} faces, median {rows[-1]['time_ms']} ms of {len(times)}", file=sys.stderr)
    with open(os.path.join(args.out, "meshlab.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()) if rows else ["mesh"])
        w.writeheader()
        w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
