#!/usr/bin/env python3
"""Peer for the PLY load benchmark: read an INRIA 3DGS PLY with `plyfile` into numpy
arrays, the way the INRIA reference (`GaussianModel.load_ply`) does, and report the median
wall time over several runs as JSON.

Usage: python3 tools/bench_plyfile.py FILE [RUNS]
Requires: pip install plyfile numpy
"""
import json
import sys
import time

import numpy as np
from plyfile import PlyData


def load(path):
    ply = PlyData.read(path)
    v = ply["vertex"]
    names = [p.name for p in v.properties]
    xyz = np.stack((np.asarray(v["x"]), np.asarray(v["y"]), np.asarray(v["z"])), axis=1)
    opacity = np.asarray(v["opacity"])[..., None]
    dc = np.stack([np.asarray(v[f"f_dc_{i}"]) for i in range(3)], axis=1)
    rest_names = sorted((n for n in names if n.startswith("f_rest_")), key=lambda n: int(n.split("_")[-1]))
    rest = np.zeros((xyz.shape[0], len(rest_names)), dtype=np.float32)
    for i, n in enumerate(rest_names):
        rest[:, i] = np.asarray(v[n])
    rest = rest.reshape((xyz.shape[0], 3, -1)).transpose(0, 2, 1).copy()
    scales = np.stack([np.asarray(v[f"scale_{i}"]) for i in range(3)], axis=1)
    rots = np.stack([np.asarray(v[f"rot_{i}"]) for i in range(4)], axis=1)
    return xyz, opacity, dc, rest, scales, rots


def main():
    path = sys.argv[1]
    runs = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    times = []
    n = 0
    for _ in range(runs):
        t0 = time.perf_counter()
        arrays = load(path)
        times.append(time.perf_counter() - t0)
        n = arrays[0].shape[0]
    times.sort()
    print(json.dumps({"peer": "plyfile+numpy", "count": n, "median_s": times[len(times) // 2], "min_s": times[0]}))


if __name__ == "__main__":
    main()
