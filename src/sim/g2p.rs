//! G2P of [`MpmSolver`]: interpolate `v` and `C` from the grid, advect, update `F` with the
//! return mapping, and write what the next P2G reads (Hu et al. 2018, the G2P of the MLS-MPM
//! substep in [`super::solver`]'s notes).
//!
//! ```text
//! v_p = Σ_i w_ip v_i,   C_p = (4/dx²) Σ_i w_ip v_i (x_i − x_p)ᵀ
//! x_p += dt v_p,        F_p ← (I + dt C_p) F_p,  return mapping, τ_p
//! ```
//!
//! One parallel pass over fixed chunks of [`PARTICLES_PER_TASK`] consecutive particles, each
//! in two steps while its arrays are in cache: the gather for the whole chunk, then the
//! constitutive update in groups of [`svd::LANES`] whose SVDs are computed together
//! ([`svd3_warm_batch`]). Chunks and groups start at fixed indices, so nothing depends on the
//! thread count, and each particle's result is independent of its group.

use glam::{Mat3, Vec3, Vec4};
use rayon::prelude::*;

use super::blocks::{BlockBins, KEY_LEFT};
use super::constitutive;
use super::grid::StaticMass;
use super::kernel::{STENCIL, Stencil, stencil_base, stencil_inside};
use super::material::MaterialParams;
use super::particles::MaterialId;
use super::solver::{CONTACT_CELLS, MpmSolver, P2gRecord, PARTICLES_PER_TASK, PREFETCH_AHEAD, prefetch};
use crate::svd::{self, Svd3, svd3_warm_batch};

/// What G2P reads besides the particles.
struct Context<'a> {
    n: usize,
    dx: f32,
    inv_dx: f32,
    dt: f32,
    nodes: &'a [Vec4],
    materials: &'a [MaterialParams],
    bins: &'a BlockBins,
    static_mass: &'a StaticMass,
    /// Whether flakes in open air skip the stress ([`super::solver::SolverConfig::dispersed`]).
    dispersed: bool,
    /// The ground plane's height, if any.
    ground: Option<f32>,
    stress_scale: f32,
    p_vol: f32,
}

impl MpmSolver {
    /// G2P for substeps of `dt` (module notes); leaves the P2G records for `dt`.
    pub(super) fn g2p(&mut self, dt: f32) {
        let dx = self.dx();
        let cx = Context {
            n: self.n,
            dx,
            inv_dx: 1.0 / dx,
            dt,
            nodes: self.grid.nodes(),
            materials: &self.materials,
            bins: &self.bins,
            static_mass: &self.static_mass,
            dispersed: self.config().dispersed,
            ground: self.config().ground_height,
            stress_scale: self.stress_scale(dt),
            p_vol: dx * dx * dx,
        };
        let p = &mut self.particles;
        self.records.resize(p.len(), P2gRecord::default());
        const T: usize = PARTICLES_PER_TASK;
        (
            self.records.par_chunks_mut(T),
            p.x.par_chunks_mut(T),
            p.v.par_chunks_mut(T),
            p.c.par_chunks_mut(T),
            p.f.par_chunks_mut(T),
            p.jp.par_chunks_mut(T),
            p.tau.par_chunks_mut(T),
            p.svd_v.par_chunks_mut(T),
            p.key.par_chunks_mut(T),
            p.material.par_chunks(T),
            p.active.par_chunks(T),
        )
            .into_par_iter()
            .for_each(|(records, x, v, c, f, jp, tau, svd_v, key, material, active)| {
                gather(&cx, x, v, c, f, active);
                const L: usize = svd::LANES;
                for g in (0..x.len()).step_by(L) {
                    let e = (g + L).min(x.len());
                    let group = Group {
                        records: &mut records[g..e],
                        f: &mut f[g..e],
                        jp: &mut jp[g..e],
                        tau: &mut tau[g..e],
                        svd_v: &mut svd_v[g..e],
                        key: &mut key[g..e],
                        x: &x[g..e],
                        v: &v[g..e],
                        c: &c[g..e],
                        material: &material[g..e],
                        active: &active[g..e],
                    };
                    constitutive_group(&cx, group);
                }
            });
        self.records_dt = Some(dt);
    }
}

/// The gather of a chunk: interpolate `v` and `C`, advect, and leave the trial deformation
/// gradient `(I + dt C) F` in `f`.
///
/// The gather is factored per axis: along each `z` row of 3 nodes the sums `Σ wz v` and
/// `Σ wz oz v` are formed once, then weighted by `wy` (and `wy oy`), then by `wx` (and
/// `wx ox`), giving `Σ w v` and the three first moments `Σ w o_d v` of the APIC `C`. The
/// particles are not sorted in space, so the grid rows of the particle a few places ahead
/// are prefetched.
fn gather(cx: &Context<'_>, xs: &mut [Vec3], vs: &mut [Vec3], cs: &mut [Mat3], fs: &mut [Mat3], actives: &[bool]) {
    let (n, inv_dx, nodes, dt) = (cx.n, cx.inv_dx, cx.nodes, cx.dt);
    for i in 0..xs.len() {
        if let (Some(&ahead), Some(true)) = (xs.get(i + PREFETCH_AHEAD), actives.get(i + PREFETCH_AHEAD))
            && stencil_inside(ahead, inv_dx, n)
        {
            let b = stencil_base(ahead, inv_dx).map(|c| c as usize);
            for ox in 0..STENCIL {
                for oy in 0..STENCIL {
                    let row = ((b[0] + ox) * n + b[1] + oy) * n + b[2];
                    prefetch(&nodes[row]);
                    prefetch(&nodes[row + STENCIL - 1]);
                }
            }
        }
        if !actives[i] {
            continue;
        }
        let (x, v, c, f) = (&mut xs[i], &mut vs[i], &mut cs[i], &mut fs[i]);
        let s = Stencil::new(*x, inv_dx);
        let wz = [0, 1, 2].map(|o| Vec4::splat(s.w[o][2]));
        let (mut sum, mut mx, mut my, mut mz) = (Vec4::ZERO, Vec4::ZERO, Vec4::ZERO, Vec4::ZERO);
        for ox in 0..STENCIL {
            let (mut sx, mut myx, mut mzx) = (Vec4::ZERO, Vec4::ZERO, Vec4::ZERO);
            for oy in 0..STENCIL {
                let row = ((s.base[0] as usize + ox) * n + s.base[1] as usize + oy) * n + s.base[2] as usize;
                let r = &nodes[row..row + STENCIL];
                let (p1, p2) = (r[1] * wz[1], r[2] * wz[2]);
                let sz = r[0] * wz[0] + p1 + p2;
                let mzr = p1 + p2 + p2;
                let wy = Vec4::splat(s.w[oy][1]);
                sx += wy * sz;
                mzx += wy * mzr;
                if oy > 0 {
                    myx += Vec4::splat(oy as f32 * s.w[oy][1]) * sz;
                }
            }
            let wx = Vec4::splat(s.w[ox][0]);
            sum += wx * sx;
            my += wx * myx;
            mz += wx * mzx;
            if ox > 0 {
                mx += Vec4::splat(ox as f32 * s.w[ox][0]) * sx;
            }
        }
        // C = (4/dx²) Σ w v_i (x_i − x_p)ᵀ with x_i − x_p = (o − fx) dx.
        let vp = sum.truncate();
        let scale = 4.0 * inv_dx;
        let col = |m: Vec4, fx: f32| (m.truncate() - vp * fx) * scale;
        *c = Mat3::from_cols(col(mx, s.fx.x), col(my, s.fx.y), col(mz, s.fx.z));
        *v = vp;
        *x += dt * vp;
        *f = (Mat3::IDENTITY + dt * *c) * *f;
    }
}

/// Up to [`svd::LANES`] consecutive particles' arrays.
struct Group<'a> {
    records: &'a mut [P2gRecord],
    f: &'a mut [Mat3],
    jp: &'a mut [f32],
    tau: &'a mut [Mat3],
    svd_v: &'a mut [Mat3],
    key: &'a mut [u32],
    x: &'a [Vec3],
    v: &'a [Vec3],
    c: &'a [Mat3],
    material: &'a [MaterialId],
    active: &'a [bool],
}

/// The return mapping and stress of the trial `F` left by [`gather`], the P2G records and
/// the block keys for the next substep, for one group.
fn constitutive_group(cx: &Context<'_>, g: Group<'_>) {
    const L: usize = svd::LANES;
    let (n, dx, inv_dx) = (cx.n, cx.dx, cx.inv_dx);
    let airborne = |x: Vec3| {
        cx.dispersed && cx.ground.is_none_or(|h| x.y - h > CONTACT_CELLS * dx) && cx.static_mass.mass_near(x) == 0.0
    };
    let mat = |k: usize| &cx.materials[g.material[k].index()];
    let mut fs = [Mat3::IDENTITY; L];
    let mut vs = [Mat3::IDENTITY; L];
    let mut any = false;
    let mut free = [false; L];
    for k in 0..g.f.len() {
        free[k] = g.active[k] && airborne(g.x[k]);
        if g.active[k] && !free[k] && constitutive::needs_svd(mat(k).kind) {
            (fs[k], vs[k], any) = (g.f[k], g.svd_v[k], true);
        }
    }
    let svds = if any { svd3_warm_batch(&fs, &vs) } else { [Svd3::default(); L] };
    for k in 0..g.f.len() {
        if !g.active[k] {
            continue;
        }
        let m = mat(k);
        if free[k] {
            (g.f[k], g.tau[k]) = (Mat3::IDENTITY, Mat3::ZERO);
        } else {
            let state = constitutive::update_with_svd(m, g.f[k], g.jp[k], &svds[k]);
            if constitutive::needs_svd(m.kind) {
                g.svd_v[k] = svds[k].v;
            }
            (g.f[k], g.jp[k], g.tau[k]) = (state.f, state.jp, state.tau);
        }
        g.records[k] = P2gRecord::new(g.x[k], g.v[k], g.c[k], g.tau[k], m.density * cx.p_vol, cx.stress_scale, dx);
        g.key[k] = if stencil_inside(g.x[k], inv_dx, n) { cx.bins.key(stencil_base(g.x[k], inv_dx)) } else { KEY_LEFT };
    }
}
