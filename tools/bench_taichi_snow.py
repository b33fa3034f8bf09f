#!/usr/bin/env python3
"""Peer for the snowfall benchmark: the paper's snow MLS-MPM on Taichi's CPU backend.

The algorithm follows taichi_elements' MPMSolver as the Let-it-Snow reference uses it:
quadratic B-spline MLS-MPM with APIC, fixed-corotated snow with Stomakhin plasticity
(theta_c = 2.5e-2, theta_s = 4.5e-3, hardening 10), p_vol = dx^3, rho = 1000, E = 0.14e6 Pa,
nu = 0.2, a 64^3 grid, a sticky ground plane, 3-cell separating walls, 13 fixed substeps per
4 ms frame, 1,000 particles every 2 frames in the band y in [0.80, 0.95] with per-particle
velocity (0, -0.5, 0) +- (0.1, 0, 0.1), and the reference's freeze rule after each frame
(|dy| < 0.001 or out of the box). The scene's Gaussians are stationary particles
(material 4): with --static-grid their grid mass is precomputed once (the trick our solver
uses); without it they are iterated in every P2G, as the reference code does.

Usage: python3 tools/bench_taichi_snow.py --stationary POINTS.f32 [--frames 500]
       [--threads 2] [--static-grid] [--ground 0.05]
POINTS.f32: little-endian float32 triples, simulation-box coordinates.
Prints one JSON line with particle-substeps/s and ms/frame at frames 100, 250, 500.
"""
import argparse
import json
import time

import numpy as np
import taichi as ti

N_GRID = 64
FRAME_DT = 4e-3
SUBSTEPS = 13  # the reference: int(4e-3 / (2e-2 * dx)) + 1
E, NU, RHO = 0.14e6, 0.2, 1000.0
BATCH, INTERVAL = 1000, 2
THRESHOLD = 1e-3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stationary", required=True)
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--static-grid", action="store_true")
    ap.add_argument("--ground", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    ti.init(arch=ti.cpu, cpu_max_num_threads=args.threads, default_fp=ti.f32, random_seed=args.seed)
    stationary = np.fromfile(args.stationary, dtype="<f4").reshape(-1, 3)
    n_static = 0 if args.static_grid else len(stationary)
    max_dynamic = BATCH * ((args.frames + INTERVAL - 1) // INTERVAL)
    cap = n_static + max_dynamic

    dx = 1.0 / N_GRID
    inv_dx = float(N_GRID)
    p_vol = dx**3
    p_mass = p_vol * RHO
    mu0 = E / (2 * (1 + NU))
    la0 = E * NU / ((1 + NU) * (1 - 2 * NU))
    dt = FRAME_DT / SUBSTEPS
    ground = args.ground

    x = ti.Vector.field(3, ti.f32, cap)
    v = ti.Vector.field(3, ti.f32, cap)
    C = ti.Matrix.field(3, 3, ti.f32, cap)
    F = ti.Matrix.field(3, 3, ti.f32, cap)
    Jp = ti.field(ti.f32, cap)
    mat = ti.field(ti.i32, cap)  # 2 snow, 4 stationary
    active = ti.field(ti.i32, cap)
    prev_y = ti.field(ti.f32, cap)
    n = ti.field(ti.i32, ())
    grid_v = ti.Vector.field(3, ti.f32, (N_GRID, N_GRID, N_GRID))
    grid_m = ti.field(ti.f32, (N_GRID, N_GRID, N_GRID))
    static_m = ti.field(ti.f32, (N_GRID, N_GRID, N_GRID))

    @ti.kernel
    def add(pos: ti.types.ndarray(), vel: ti.types.ndarray(), count: ti.i32, material: ti.i32):
        start = n[None]
        for i in range(count):
            p = start + i
            x[p] = ti.Vector([pos[i, 0], pos[i, 1], pos[i, 2]])
            v[p] = ti.Vector([vel[i, 0], vel[i, 1], vel[i, 2]])
            C[p] = ti.Matrix.zero(ti.f32, 3, 3)
            F[p] = ti.Matrix.identity(ti.f32, 3)
            Jp[p] = 1.0
            mat[p] = material
            active[p] = 1
            prev_y[p] = pos[i, 1]
        n[None] = start + count

    @ti.kernel
    def splat_static(pos: ti.types.ndarray(), count: ti.i32):
        for i in range(count):
            xp = ti.Vector([pos[i, 0], pos[i, 1], pos[i, 2]])
            base = (xp * inv_dx - 0.5).cast(int)
            fx = xp * inv_dx - base.cast(float)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            inside = base.min() >= 0 and base.max() + 2 < N_GRID
            if inside:
                for i_, j_, k_ in ti.static(ti.ndrange(3, 3, 3)):
                    off = ti.Vector([i_, j_, k_])
                    static_m[base + off] += w[i_][0] * w[j_][1] * w[k_][2] * p_mass

    @ti.kernel
    def substep():
        for I in ti.grouped(grid_m):
            grid_v[I] = ti.Vector.zero(ti.f32, 3)
            grid_m[I] = 0.0
        for p in range(n[None]):
            if active[p] == 0:
                continue
            base = (x[p] * inv_dx - 0.5).cast(int)
            if base.min() < 0 or base.max() + 2 >= N_GRID:
                continue
            fx = x[p] * inv_dx - base.cast(float)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            affine = ti.Matrix.zero(ti.f32, 3, 3)
            if mat[p] == 2:
                F[p] = (ti.Matrix.identity(ti.f32, 3) + dt * C[p]) @ F[p]
                h = ti.exp(10.0 * (1.0 - Jp[p]))
                mu, la = mu0 * h, la0 * h
                U, sig, V = ti.svd(F[p])
                J = 1.0
                for d in ti.static(range(3)):
                    new_sig = ti.min(ti.max(sig[d, d], 1 - 2.5e-2), 1 + 4.5e-3)
                    Jp[p] *= sig[d, d] / new_sig
                    sig[d, d] = new_sig
                    J *= new_sig
                F[p] = U @ sig @ V.transpose()
                stress = 2 * mu * (F[p] - U @ V.transpose()) @ F[p].transpose() + ti.Matrix.identity(
                    ti.f32, 3
                ) * la * J * (J - 1)
                affine = (-dt * p_vol * 4 * inv_dx * inv_dx) * stress + p_mass * C[p]
            for i_, j_, k_ in ti.static(ti.ndrange(3, 3, 3)):
                off = ti.Vector([i_, j_, k_])
                dpos = (off.cast(float) - fx) * dx
                weight = w[i_][0] * w[j_][1] * w[k_][2]
                grid_v[base + off] += weight * (p_mass * v[p] + affine @ dpos)
                grid_m[base + off] += weight * p_mass
        for I in ti.grouped(grid_m):
            m = grid_m[I] + static_m[I]
            if m > 0:
                vel = grid_v[I] / m + dt * ti.Vector([0.0, -9.8, 0.0])
                if I[1] * dx < ground:
                    vel = ti.Vector.zero(ti.f32, 3)
                for d in ti.static(range(3)):
                    if I[d] < 3 and vel[d] < 0:
                        vel[d] = 0
                    if I[d] > N_GRID - 3 and vel[d] > 0:
                        vel[d] = 0
                grid_v[I] = vel
        for p in range(n[None]):
            if active[p] == 0 or mat[p] != 2:
                continue
            base = (x[p] * inv_dx - 0.5).cast(int)
            if base.min() < 0 or base.max() + 2 >= N_GRID:
                active[p] = 0
                continue
            fx = x[p] * inv_dx - base.cast(float)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            new_v = ti.Vector.zero(ti.f32, 3)
            new_C = ti.Matrix.zero(ti.f32, 3, 3)
            for i_, j_, k_ in ti.static(ti.ndrange(3, 3, 3)):
                off = ti.Vector([i_, j_, k_])
                dpos = off.cast(float) - fx
                g_v = grid_v[base + off]
                weight = w[i_][0] * w[j_][1] * w[k_][2]
                new_v += weight * g_v
                new_C += 4 * inv_dx * weight * g_v.outer_product(dpos)
            v[p], C[p] = new_v, new_C
            x[p] += dt * v[p]

    @ti.kernel
    def freeze() -> ti.i32:
        live = 0
        for p in range(n[None]):
            if active[p] == 1 and mat[p] == 2:
                y = x[p][1]
                out = x[p][0] < 0 or x[p][0] > 1 or x[p][2] < 0 or x[p][2] > 1 or y < 0
                if ti.abs(y - prev_y[p]) < THRESHOLD or out:
                    active[p] = 0
                else:
                    live += 1
                prev_y[p] = y
        return live

    if args.static_grid:
        splat_static(stationary.astype(np.float32), len(stationary))
    else:
        add(stationary.astype(np.float32), np.zeros_like(stationary, dtype=np.float32), len(stationary), 4)

    rng = np.random.default_rng(args.seed)
    frame_ms = []
    frame_ps = []
    live = 0
    for f in range(args.frames):
        t0 = time.perf_counter()
        if f % INTERVAL == 0:
            pos = np.stack(
                [rng.uniform(0.05, 0.95, BATCH), rng.uniform(0.80, 0.95, BATCH), rng.uniform(0.05, 0.95, BATCH)], 1
            ).astype(np.float32)
            vel = np.zeros((BATCH, 3), np.float32)
            vel[:, 0] = rng.uniform(-0.1, 0.1, BATCH)
            vel[:, 1] = -0.5
            vel[:, 2] = rng.uniform(-0.1, 0.1, BATCH)
            add(pos, vel, BATCH, 2)
            live += BATCH
        for _ in range(SUBSTEPS):
            substep()
        frame_ps.append(live * SUBSTEPS)  # live weather particles entering the frame
        live = freeze()
        ti.sync()
        frame_ms.append((time.perf_counter() - t0) * 1e3)
    # Frame 0 includes Taichi's JIT compilation of every kernel: leave it out of the rate.
    total = sum(frame_ms[1:]) / 1e3
    particle_substeps = sum(frame_ps[1:])

    def at(k):
        # mean over the 10 frames ending at frame k (1-based), if run that far
        return float(np.mean(frame_ms[max(0, k - 10) : k])) if len(frame_ms) >= k else None

    print(
        json.dumps(
            {
                "peer": "taichi-" + ".".join(map(str, ti.__version__)) + "-cpu",
                "threads": args.threads,
                "static_grid": args.static_grid,
                "stationary": len(stationary),
                "frames": args.frames,
                "seconds": total,
                "particle_substeps_per_s": particle_substeps / total,
                "ms_per_frame_at": {"100": at(100), "250": at(250), "500": at(500)},
                "live_at_end": int(live),
            }
        )
    )


if __name__ == "__main__":
    main()
