#!/usr/bin/env python3
"""Open3D peer of `benches/tsdf.rs`: fuse the same depth maps with Open3D's tensor
VoxelBlockGrid (CPU), extract its mesh, and compare it with ours.

    python3 tools/bench_open3d_tsdf.py DIR

DIR holds what the Rust bench wrote: depth_NNN.f32 (raw little-endian float32, row-major,
camera-space z, 0 = invalid), cameras.json (width, height, fx, fy, cx, cy and the 4x4
world-to-camera matrix, row-major, COLMAP axes) and runs.json (per resolution: voxel, trunc,
depth_trunc in scene units, our mesh file, time and peak heap).

Per resolution a child process integrates every view (compute_unique_block_coordinates +
integrate, trunc_voxel_multiplier = trunc / voxel, depth_scale 1, depth_max = depth_trunc),
extracts the triangle mesh (weight > 0.5, i.e. observed at least once, as ours), writes it
(compared with our unfiltered run) and applies 2DGS's cluster filter (keep clusters of
>= max(50th largest, 50) triangles), as our pipeline does (compared with our filtered runs).
Times: fuse + extract (+ the filter for the filtered comparison). Its peak memory is the growth of the child's peak RSS (VmHWM) over its RSS after the
depth maps were loaded. Pixel centres: ours sample (i + 1/2, j + 1/2), Open3D unprojects
integer pixel coordinates, so Open3D gets cx - 1/2, cy - 1/2: the same rays.

Distances are point-to-mesh (Open3D RaycastingScene.compute_distance): every vertex of our
mesh to Open3D's and every vertex of Open3D's to ours; p50 / p95 in scene units and voxels.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import open3d as o3d
import open3d.core as o3c


def rss_kib(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def load_views(folder):
    with open(os.path.join(folder, "cameras.json")) as f:
        cams = json.load(f)
    views = []
    for i, c in enumerate(cams):
        d = np.fromfile(os.path.join(folder, f"depth_{i:03d}.f32"), dtype="<f4").reshape(c["height"], c["width"])
        K = np.array([[c["fx"], 0, c["cx"] - 0.5], [0, c["fy"], c["cy"] - 0.5], [0, 0, 1]], dtype=np.float64)
        E = np.array(c["w2c"], dtype=np.float64).reshape(4, 4)
        views.append((d, K, E))
    return views


def run_one(folder, res):
    with open(os.path.join(folder, "runs.json")) as f:
        run = next(r for r in json.load(f)["runs"] if r["res"] == res)  # the first scope's block count
    views = load_views(folder)
    base = rss_kib("VmRSS")
    device = o3c.Device("CPU:0")
    voxel, trunc, depth_max = run["voxel"], run["trunc"], run["depth_trunc"]
    mult = trunc / voxel
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"),
        attr_dtypes=(o3c.float32, o3c.float32),
        attr_channels=((1), (1)),
        voxel_size=voxel,
        block_resolution=8,
        block_count=max(1000, int(run["ours_blocks"] * 1.5)),
        device=device,
    )
    t0 = time.perf_counter()
    for d, K, E in views:
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d), device=device))
        intr = o3c.Tensor(K, o3c.float64)
        extr = o3c.Tensor(E, o3c.float64)
        coords = vbg.compute_unique_block_coordinates(depth, intr, extr, 1.0, depth_max, mult)
        vbg.integrate(coords, depth, intr, extr, 1.0, depth_max, mult)
    t1 = time.perf_counter()
    mesh = vbg.extract_triangle_mesh(weight_threshold=0.5).to_legacy()
    t2 = time.perf_counter()
    raw = os.path.join(folder, f"open3d_raw_{res}.ply")
    o3d.io.write_triangle_mesh(raw, mesh)
    raw_triangles = len(mesh.triangles)
    t2b = time.perf_counter()
    tri_clusters, cluster_n, _ = mesh.cluster_connected_triangles()
    tri_clusters, cluster_n = np.asarray(tri_clusters), np.asarray(cluster_n)
    n_cluster = np.sort(cluster_n.copy())[-50] if len(cluster_n) >= 50 else 0
    n_cluster = max(n_cluster, 50)
    mesh.remove_triangles_by_mask(cluster_n[tri_clusters] < n_cluster)
    mesh.remove_unreferenced_vertices()
    mesh.remove_degenerate_triangles()
    t3 = time.perf_counter() - (t2b - t2)
    out = os.path.join(folder, f"open3d_{res}.ply")
    o3d.io.write_triangle_mesh(out, mesh)
    peak = rss_kib("VmHWM")
    print(json.dumps({
        "res": res,
        "fuse_s": t1 - t0,
        "extract_s": t2 - t1,
        "clean_s": t3 - t2,
        "total_s": t3 - t0,
        "peak_bytes": max(0, peak - base) * 1024,
        "blocks": int(vbg.hashmap().size()),
        "triangles": len(mesh.triangles),
        "mesh": out,
        "raw_mesh": raw,
        "raw_triangles": raw_triangles,
    }))


def distances(src_vertices, mesh):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3c.Tensor(src_vertices.astype(np.float32))).numpy()


def main():
    folder = sys.argv[1]
    if len(sys.argv) > 3 and sys.argv[2] == "--run":
        run_one(folder, int(sys.argv[3]))
        return
    with open(os.path.join(folder, "runs.json")) as f:
        runs = json.load(f)["runs"]
    peers = {}
    print(f"Open3D {o3d.__version__} tensor VoxelBlockGrid on CPU, same depth maps, one process per resolution")
    header = f"{'res':>6} {'ours':>12} {'o3d s':>8} {'ours s':>8} {'o3d/ours':>9} {'o3d MiB':>8} {'ours MiB':>9} {'o3d tris':>9} {'ours tris':>10}"
    header += "  ours->o3d p50/p95 (voxels)  o3d->ours p50/p95 (voxels)"
    print(header)
    for run in runs:
        res = run["res"]
        if res not in peers:
            child = subprocess.run([sys.executable, __file__, folder, "--run", str(res)], capture_output=True, text=True)
            if child.returncode != 0:
                print(f"{res:>6} Open3D failed: {child.stderr.strip()[-500:]}")
                continue
            peers[res] = json.loads(child.stdout.strip().splitlines()[-1])
        peer = peers[res]
        ours = o3d.io.read_triangle_mesh(run["ours_ply"])
        clean = run.get("clean", True)
        theirs = o3d.io.read_triangle_mesh(peer["mesh"] if clean else peer["raw_mesh"])
        o3d_s = peer["total_s"] if clean else peer["fuse_s"] + peer["extract_s"]
        o3d_tris = peer["triangles"] if clean else peer["raw_triangles"]
        a = distances(np.asarray(ours.vertices), theirs)
        b = distances(np.asarray(theirs.vertices), ours)
        v = run["voxel"]
        q = lambda x, p: float(np.percentile(x, p))
        print(
            f"{res:>6} {run['scope'] + ('' if clean else ' raw'):>12} {o3d_s:>8.2f} {run['ours_s']:>8.2f} {o3d_s / run['ours_s']:>9.2f} "
            f"{peer['peak_bytes'] / 2**20:>8.1f} {run['ours_peak_bytes'] / 2**20:>9.1f} {o3d_tris:>9} "
            f"{run['ours_triangles']:>10}  {q(a, 50) / v:>8.3f} / {q(a, 95) / v:<8.3f}          "
            f"{q(b, 50) / v:>8.3f} / {q(b, 95) / v:<8.3f}"
        )
        print(
            f"       Open3D: fuse {peer['fuse_s']:.2f} s, extract {peer['extract_s']:.2f} s, clean {peer['clean_s']:.2f} s, "
            f"{peer['blocks']} blocks; ours: fuse {run['ours_fuse_s']:.2f} s, {run['ours_blocks']} blocks; "
            f"distances in scene units: {q(a, 50):.5f}/{q(a, 95):.5f}, {q(b, 50):.5f}/{q(b, 95):.5f}"
        )
        sys.stdout.flush()


if __name__ == "__main__":
    main()
