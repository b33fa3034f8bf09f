#!/usr/bin/env python3
"""Independent numpy reference rasteriser for 3D Gaussian splats, the peer of
`benches/raster.rs`.

It re-implements the INRIA / gsplat forward pass from the equations alone, in float64, sharing
no code with the Rust renderer:

* cull: non-finite parameters, zero quaternion, sigmoid(opacity) < 1/255, camera z <= near or
  z >= far, square [mean +- r] outside the image;
* EWA: Sigma2D = J W R S S^T R^T W^T J^T + 0.3 I, J evaluated at x/z, y/z clamped to the frustum
  widened by 0.3 tan(fov/2) (INRIA computeCov2D / gsplat); conic = inverse;
  r = ceil(3 sqrt(mid + sqrt(max(0.1, mid^2 - det))));
* colour: real SH (degree from the file, capped by max_sh_degree) at normalise(mean - centre),
  + 0.5, clamped at 0;
* binning: a Gaussian goes to tiles floor((u - r)/16) ..= floor((u + r)/16) (and in y);
* per tile, vectorised over (Gaussians x pixels): pixel (i, j) samples (i + 0.5, j + 0.5);
  alpha = min(0.99, o exp(power)), dropped if power > 0 or alpha < 1/255; a pixel stops before
  the first Gaussian that would take T below 1e-4. Front to back in (depth, index) order.

Usage: python3 tools/bench_reference_raster.py SCENE.ply CAMERA_JSON OUT.f32 [RUNS]
CAMERA_JSON: {"width", "height", "fx", "fy", "cx", "cy", "near", "far",
              "world_to_camera": 3x4 row-major [R | t], "background": [r, g, b], "max_sh_degree"}
OUT.f32 receives the last render as little-endian float32, height x width x 4 (r, g, b, alpha).
Prints one JSON line: {"ms_per_frame": median over RUNS (default 1), "visible": ..., "pairs": ...}.
Requires numpy and plyfile.
"""
import json
import sys
import time

import numpy as np
from plyfile import PlyData

TILE = 16
LOW_PASS = 0.3
FRUSTUM_GUARD = 0.3
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
# Real SH normalisations, from their closed forms (sqrt((2l+1)/(4 pi)) families).
PI = np.pi
C0 = 0.5 / np.sqrt(PI)
C1 = np.sqrt(3.0 / (4.0 * PI))
C2 = [0.5 * np.sqrt(15 / PI), -0.5 * np.sqrt(15 / PI), 0.25 * np.sqrt(5 / PI), -0.5 * np.sqrt(15 / PI),
      0.25 * np.sqrt(15 / PI)]
C3 = [-0.25 * np.sqrt(35 / (2 * PI)), 0.5 * np.sqrt(105 / PI), -0.25 * np.sqrt(21 / (2 * PI)),
      0.25 * np.sqrt(7 / PI), -0.25 * np.sqrt(21 / (2 * PI)), 0.25 * np.sqrt(105 / PI),
      -0.25 * np.sqrt(35 / (2 * PI))]


def load(path):
    v = PlyData.read(path)["vertex"]
    names = [p.name for p in v.properties]
    col = lambda n: np.asarray(v[n], dtype=np.float64)
    xyz = np.stack([col("x"), col("y"), col("z")], 1)
    dc = np.stack([col(f"f_dc_{i}") for i in range(3)], 1)
    rest_names = sorted((n for n in names if n.startswith("f_rest_")), key=lambda n: int(n.split("_")[-1]))
    per_channel = len(rest_names) // 3
    if rest_names:
        rest = np.stack([col(n) for n in rest_names], 1).reshape(len(xyz), 3, per_channel).transpose(0, 2, 1)
    else:
        rest = np.zeros((len(xyz), 0, 3))
    degree = {0: 0, 3: 1, 8: 2, 15: 3}[per_channel]
    return dict(
        xyz=xyz, dc=dc, rest=rest, degree=degree,
        opacity=col("opacity"),
        scale=np.stack([col(f"scale_{i}") for i in range(3)], 1),
        rot=np.stack([col(f"rot_{i}") for i in range(4)], 1),
    )


def sh_colour(degree, dc, rest, d):
    x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    c = C0 * dc
    if degree >= 1:
        c = c - C1 * y * rest[:, 0] + C1 * z * rest[:, 1] - C1 * x * rest[:, 2]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        c = (c + C2[0] * x * y * rest[:, 3] + C2[1] * y * z * rest[:, 4] + C2[2] * (2 * zz - xx - yy) * rest[:, 5]
             + C2[3] * x * z * rest[:, 6] + C2[4] * (xx - yy) * rest[:, 7])
    if degree >= 3:
        c = (c + C3[0] * y * (3 * xx - yy) * rest[:, 8] + C3[1] * x * y * z * rest[:, 9]
             + C3[2] * y * (4 * zz - xx - yy) * rest[:, 10] + C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * rest[:, 11]
             + C3[4] * x * (4 * zz - xx - yy) * rest[:, 12] + C3[5] * z * (xx - yy) * rest[:, 13]
             + C3[6] * x * (xx - 3 * yy) * rest[:, 14])
    return np.maximum(c + 0.5, 0.0)


def quat_to_matrix(q):
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1),
    ], 1)


def project(g, cam):
    W, H = cam["width"], cam["height"]
    fx, fy, cx, cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
    Rt = np.asarray(cam["world_to_camera"], dtype=np.float64)
    R, t = Rt[:, :3], Rt[:, 3]
    with np.errstate(over="ignore", invalid="ignore"):
        opacity = 1.0 / (1.0 + np.exp(-g["opacity"]))
    qn2 = np.sum(g["rot"] ** 2, 1)
    finite = (np.all(np.isfinite(g["xyz"]), 1) & np.all(np.isfinite(g["scale"]), 1) & np.all(np.isfinite(g["rot"]), 1)
              & np.all(np.isfinite(g["dc"]), 1) & np.all(np.isfinite(g["rest"]), (1, 2)) & ~np.isnan(g["opacity"]))
    keep = finite & (qn2 >= 1e-12) & (opacity >= ALPHA_MIN)
    p = g["xyz"] @ R.T + t
    keep &= (p[:, 2] > cam["near"]) & (p[:, 2] < cam["far"])
    idx = np.nonzero(keep)[0]
    p, q = p[idx], g["rot"][idx] / np.sqrt(qn2[idx])[:, None]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    u, v = fx * x / z + cx, fy * y / z + cy
    # Sigma_cam = W R S^2 R^T W^T.
    L = R[None] @ quat_to_matrix(q) * np.exp(g["scale"][idx])[:, None, :]
    cov_cam = L @ L.transpose(0, 2, 1)
    tan_x, tan_y = 0.5 * W / fx, 0.5 * H / fy
    xz = np.clip(x / z, -(cx / fx + FRUSTUM_GUARD * tan_x), (W - cx) / fx + FRUSTUM_GUARD * tan_x)
    yz = np.clip(y / z, -(cy / fy + FRUSTUM_GUARD * tan_y), (H - cy) / fy + FRUSTUM_GUARD * tan_y)
    J = np.zeros((len(idx), 2, 3))
    J[:, 0, 0], J[:, 0, 2] = fx / z, -fx * xz / z
    J[:, 1, 1], J[:, 1, 2] = fy / z, -fy * yz / z
    cov2 = J @ cov_cam @ J.transpose(0, 2, 1)
    a, b, c = cov2[:, 0, 0] + LOW_PASS, cov2[:, 0, 1], cov2[:, 1, 1] + LOW_PASS
    det = a * c - b * b
    mid = 0.5 * (a + c)
    with np.errstate(invalid="ignore"):
        radius = np.ceil(3.0 * np.sqrt(mid + np.sqrt(np.maximum(0.1, mid * mid - det))))
    ok = (det > 0) & (u + radius >= 0) & (u - radius < W) & (v + radius >= 0) & (v - radius < H)
    sel = np.nonzero(ok)[0]
    gi = idx[sel]
    centre = -R.T @ t
    d = g["xyz"][gi] - centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    colour = sh_colour(min(g["degree"], cam.get("max_sh_degree", 3)), g["dc"][gi], g["rest"][gi], d)
    det = det[sel]
    conic = np.stack([c[sel] / det, -b[sel] / det, a[sel] / det], 1)
    order = np.lexsort((gi, z[sel]))  # depth, then index
    return dict(u=u[sel][order], v=v[sel][order], z=z[sel][order], conic=conic[order], colour=colour[order],
                opacity=opacity[gi][order], radius=radius[sel][order])


def rasterise(s, cam):
    W, H = cam["width"], cam["height"]
    bg = np.asarray(cam.get("background", [0, 0, 0]), dtype=np.float64)
    out = np.zeros((H, W, 4))
    tx0 = np.floor((s["u"] - s["radius"]) / TILE)
    tx1 = np.floor((s["u"] + s["radius"]) / TILE)
    ty0 = np.floor((s["v"] - s["radius"]) / TILE)
    ty1 = np.floor((s["v"] + s["radius"]) / TILE)
    pairs = 0
    for ty in range((H + TILE - 1) // TILE):
        in_row = np.nonzero((ty0 <= ty) & (ty1 >= ty))[0]
        for tx in range((W + TILE - 1) // TILE):
            ids = in_row[(tx0[in_row] <= tx) & (tx1[in_row] >= tx)]  # stays in depth order
            pairs += len(ids)
            xs = np.arange(tx * TILE, min(W, (tx + 1) * TILE))
            ys = np.arange(ty * TILE, min(H, (ty + 1) * TILE))
            px, py = np.meshgrid(xs + 0.5, ys + 0.5)
            px, py = px.ravel(), py.ravel()
            if len(ids) == 0:
                out[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1, :3] = bg
                continue
            dx = s["u"][ids, None] - px[None]
            dy = s["v"][ids, None] - py[None]
            A, B, C = s["conic"][ids, 0, None], s["conic"][ids, 1, None], s["conic"][ids, 2, None]
            power = -0.5 * (A * dx * dx + C * dy * dy) - B * dx * dy
            alpha = np.minimum(ALPHA_MAX, s["opacity"][ids, None] * np.exp(np.minimum(power, 0.0)))
            alpha[(power > 0) | (alpha < ALPHA_MIN)] = 0.0
            t_after = np.cumprod(1.0 - alpha, axis=0)
            # T only decreases, so "not yet stopped" is simply T_after >= 1e-4.
            used = t_after >= T_MIN
            t_before = np.vstack([np.ones((1, len(px))), t_after[:-1]])
            w = np.where(used, alpha * t_before, 0.0)
            t_final = np.prod(np.where(used, 1.0 - alpha, 1.0), axis=0)
            rgb = w.T @ s["colour"][ids] + t_final[:, None] * bg
            tile = np.concatenate([rgb, (1.0 - t_final)[:, None]], 1)
            out[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1] = tile.reshape(len(ys), len(xs), 4)
    return out, pairs


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene, cam, out_path = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
    runs = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    g = load(scene)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        s = project(g, cam)
        image, pairs = rasterise(s, cam)
        times.append(time.perf_counter() - start)
    image.astype("<f4").tofile(out_path)
    print(json.dumps({"ms_per_frame": 1e3 * sorted(times)[len(times) // 2], "visible": int(len(s["u"])),
                      "pairs": int(pairs)}))


if __name__ == "__main__":
    main()
