//! The guidance arithmetic between the networks, on plain slices: network inputs and outputs
//! are `f32` (what the graphs take and give), everything computed from them is `f64` until it
//! becomes a network input or the returned gradient again, and the timestep's ᾱ is an `f64`
//! scalar. This is the convention of the export's references (`tools/cogvideox/reference.py`),
//! which the tests reproduce to ~1e-6.
//!
//! Layouts: latents in the VAE layout [1, C, F', h, w] (C order); the transformer wants
//! [B, F', C, h, w] ([`vae_to_dit`], [`dit_to_vae`]); clips as [1, 3, F, H, W] ([`clip_tensor`]).
//!
//! **Latent SDS** (the authors' `CogVideoXDirectGuidance`, threestudio's CFG convention):
//!
//! ```text
//! z   = k·mean                        or k·(mean + exp(½ logvar)·ε_post)     (posterior sample)
//! zt  = f32(√ᾱ z + √(1−ᾱ) ε)
//! v̂   = v_pos + s·(v_pos − v_neg);   ẑ0 = √ᾱ zt − √(1−ᾱ) v̂
//! g   = (1−ᾱ)(z − ẑ0);               |L| = ½‖g‖²/F;   ∂L/∂z = g/F
//! ```
//!
//! Since z − ẑ0 = √((1−ᾱ)/ᾱ)(ε̂ − ε), this is ε-space SDS (Poole et al. 2023) with
//! w(t) = (1−ᾱ)^{3/2}/√ᾱ. Back through z = k·(mean + σ·ε_post), σ = exp(½ logvar):
//! ∂L/∂mean = k·∂L/∂z and ∂L/∂logvar = k·∂L/∂z ⊙ ε_post ⊙ ½σ ([`encoder_cotangents`]); the
//! encoder VJP graph turns both into ∂L/∂(2x − 1), and ∂L/∂x is twice that.
//!
//! **Image-space SDS** (HiFA, Zhu et al. 2024; threestudio's `use_img_loss`): decode the
//! one-step estimate, x̂0 = clamp((D(ẑ0/k) + 1)/2, 0, 1), and pull the clip toward it:
//! ∂L/∂x = λ·√(ᾱ(1−ᾱ))·(x − x̂0)/F, L_img = ½λ√(ᾱ(1−ᾱ))‖x − x̂0‖²/F ([`image_space`]). No
//! gradient goes through the encoder.
//!
//! **NFSD** (Katzir et al., *Noise-Free Score Distillation*, ICLR 2024), with the
//! ε-predictions ε̂(v) = √ᾱ v + √(1−ᾱ) zt of the three text conditions:
//!
//! ```text
//! δ_C = ε̂(v_pos) − ε̂(v_null)
//! δ_D = ε̂(v_null)                 if t < 200   (small t: the null prediction is the noise)
//!     = ε̂(v_null) − ε̂(v_neg)      otherwise
//! g   = (1−ᾱ)·√((1−ᾱ)/ᾱ)·(δ_D + s·δ_C)
//! ```
//!
//! which is undefined at ᾱ = 0 (t = 999 with the zero-terminal-SNR schedule): [`nfsd_residual`]
//! returns `None` there rather than dividing by zero.

use glam::Vec3;

/// NFSD's small-timestep threshold (Katzir et al. §4: below it δ_D is the null prediction).
pub const NFSD_SMALL_T: u32 = 200;

/// [C, F, h, w] (batch 1) → [F, C, h, w].
pub fn vae_to_dit(z: &[f32], [c, f, h, w]: [usize; 4]) -> Vec<f32> {
    let plane = h * w;
    let mut out = vec![0.0f32; z.len()];
    for ci in 0..c {
        for fi in 0..f {
            let src = (ci * f + fi) * plane;
            let dst = (fi * c + ci) * plane;
            out[dst..dst + plane].copy_from_slice(&z[src..src + plane]);
        }
    }
    out
}

/// [F, C, h, w] → [C, F, h, w] (batch 1); `v` may hold several batch rows, row `row` is taken.
pub fn dit_to_vae(v: &[f32], row: usize, [c, f, h, w]: [usize; 4]) -> Vec<f32> {
    let plane = h * w;
    let n = c * f * plane;
    let v = &v[row * n..(row + 1) * n];
    let mut out = vec![0.0f32; n];
    for fi in 0..f {
        for ci in 0..c {
            let src = (fi * c + ci) * plane;
            let dst = (ci * f + fi) * plane;
            out[dst..dst + plane].copy_from_slice(&v[src..src + plane]);
        }
    }
    out
}

/// A clip (frames of row-major RGB) as the tensor [1, 3, F, H, W] of its values x.
pub fn clip_tensor(frames: &[Vec<Vec3>]) -> Vec<f32> {
    let f = frames.len();
    let p = frames.first().map_or(0, Vec::len);
    let mut out = vec![0.0f32; 3 * f * p];
    for (fi, image) in frames.iter().enumerate() {
        for (pi, c) in image.iter().enumerate() {
            for (ch, v) in c.to_array().into_iter().enumerate() {
                out[(ch * f + fi) * p + pi] = v;
            }
        }
    }
    out
}

/// The encoder's input 2x − 1 (the VAE takes [−1, 1]).
pub fn encoder_input(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&v| (2.0 * f64::from(v) - 1.0) as f32).collect()
}

/// The tensor [1, 3, F, H, W] (`scale`·values) back as per-frame per-pixel RGB.
pub fn tensor_clip(t: &[f32], frames: usize, pixels: usize, scale: f32) -> Vec<Vec<Vec3>> {
    (0..frames)
        .map(|fi| {
            (0..pixels)
                .map(|pi| {
                    let at = |ch: usize| scale * t[(ch * frames + fi) * pixels + pi];
                    Vec3::new(at(0), at(1), at(2))
                })
                .collect()
        })
        .collect()
}

/// z = k·mean, or k·(mean + exp(½ logvar)·ε_post) with `posterior = Some((logvar, ε_post))`.
pub fn latent(mean: &[f32], posterior: Option<(&[f32], &[f32])>, k: f64) -> Vec<f64> {
    match posterior {
        None => mean.iter().map(|&m| k * f64::from(m)).collect(),
        Some((logvar, eps)) => mean
            .iter()
            .zip(logvar)
            .zip(eps)
            .map(|((&m, &lv), &e)| k * (f64::from(m) + (0.5 * f64::from(lv)).exp() * f64::from(e)))
            .collect(),
    }
}

/// zt = f32(√ᾱ z + √(1−ᾱ) ε).
pub fn noisy_latent(z: &[f64], eps: &[f32], alpha_bar: f64) -> Vec<f32> {
    let (sa, sb) = (alpha_bar.sqrt(), (1.0 - alpha_bar).sqrt());
    z.iter().zip(eps).map(|(&z, &e)| (sa * z + sb * f64::from(e)) as f32).collect()
}

/// ẑ0 = √ᾱ zt − √(1−ᾱ)·(v_pos + s·(v_pos − v_neg)).
pub fn predicted_x0(zt: &[f32], v_pos: &[f32], v_neg: &[f32], alpha_bar: f64, scale: f64) -> Vec<f64> {
    let (sa, sb) = (alpha_bar.sqrt(), (1.0 - alpha_bar).sqrt());
    zt.iter()
        .zip(v_pos)
        .zip(v_neg)
        .map(|((&x, &p), &n)| {
            let (p, n) = (f64::from(p), f64::from(n));
            sa * f64::from(x) - sb * (p + scale * (p - n))
        })
        .collect()
}

/// g = (1−ᾱ)(z − ẑ0).
pub fn sds_residual(z: &[f64], z0_hat: &[f64], alpha_bar: f64) -> Vec<f64> {
    z.iter().zip(z0_hat).map(|(&z, &x0)| (1.0 - alpha_bar) * (z - x0)).collect()
}

/// NFSD's g (see the module notes); `None` when ᾱ = 0, where √((1−ᾱ)/ᾱ) is infinite.
pub fn nfsd_residual(
    zt: &[f32],
    [v_pos, v_neg, v_null]: [&[f32]; 3],
    t: u32,
    alpha_bar: f64,
    scale: f64,
) -> Option<Vec<f64>> {
    if alpha_bar <= 0.0 {
        return None;
    }
    let (sa, sb) = (alpha_bar.sqrt(), (1.0 - alpha_bar).sqrt());
    let w = (1.0 - alpha_bar) * ((1.0 - alpha_bar) / alpha_bar).sqrt();
    let small = t < NFSD_SMALL_T;
    Some(
        (0..zt.len())
            .map(|i| {
                let x = sb * f64::from(zt[i]);
                let eps = |v: &[f32]| sa * f64::from(v[i]) + x;
                let null = eps(v_null);
                let d_c = eps(v_pos) - null;
                let d_d = if small { null } else { null - eps(v_neg) };
                w * (d_d + scale * d_c)
            })
            .collect(),
    )
}

/// ½‖g‖²/F.
pub fn half_squared_norm(g: &[f64], frames: u32) -> f64 {
    0.5 * g.iter().map(|v| v * v).sum::<f64>() / f64::from(frames.max(1))
}

/// The encoder VJP's cotangents for ∂L/∂z = g/F: cot_mean = k·g/F, and cot_logvar =
/// k·g/F ⊙ ε_post ⊙ ½exp(½ logvar) for the posterior sample (zeros for the mean).
pub fn encoder_cotangents(g: &[f64], k: f64, frames: u32, posterior: Option<(&[f32], &[f32])>) -> (Vec<f32>, Vec<f32>) {
    let f = f64::from(frames.max(1));
    let cot_mean: Vec<f32> = g.iter().map(|&g| (k * g / f) as f32).collect();
    let cot_logvar = match posterior {
        None => vec![0.0; g.len()],
        Some((logvar, eps)) => g
            .iter()
            .zip(logvar)
            .zip(eps)
            .map(|((&g, &lv), &e)| (k * g / f * f64::from(e) * 0.5 * (0.5 * f64::from(lv)).exp()) as f32)
            .collect(),
    };
    (cot_mean, cot_logvar)
}

/// The decoder's input f32(ẑ0/k) (the decoder takes unscaled latents).
pub fn decoder_input(z0_hat: &[f64], k: f64) -> Vec<f32> {
    z0_hat.iter().map(|&v| (v / k) as f32).collect()
}

/// What the image-space variant gives.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageSpace {
    /// x̂0 = clamp((D + 1)/2, 0, 1), [1, 3, F, H, W].
    pub x0_hat: Vec<f32>,
    /// ∂L/∂x = λ√(ᾱ(1−ᾱ))(x − x̂0)/F, [1, 3, F, H, W].
    pub grad: Vec<f32>,
    /// L_img = ½λ√(ᾱ(1−ᾱ))‖x − x̂0‖²/F (pixel units).
    pub loss: f64,
}

/// The image-space gradient of the clip `x` ([0, 1]) toward the decoded `decoded` ([−1, 1]).
pub fn image_space(x: &[f32], decoded: &[f32], alpha_bar: f64, lambda: f64, frames: u32) -> ImageSpace {
    let w = lambda * (alpha_bar * (1.0 - alpha_bar)).sqrt();
    let f = f64::from(frames.max(1));
    let mut sq = 0.0f64;
    let mut x0_hat = Vec::with_capacity(x.len());
    let mut grad = Vec::with_capacity(x.len());
    for (&xv, &d) in x.iter().zip(decoded) {
        let target = ((f64::from(d) + 1.0) / 2.0).clamp(0.0, 1.0);
        let diff = f64::from(xv) - target;
        sq += diff * diff;
        x0_hat.push(target as f32);
        grad.push((w * diff / f) as f32);
    }
    ImageSpace { x0_hat, grad, loss: 0.5 * w * sq / f }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_round_trip() {
        let dims = [2, 3, 2, 2];
        let z: Vec<f32> = (0..24).map(|i| i as f32).collect();
        let d = vae_to_dit(&z, dims);
        // (c=1, f=2, pixel 1) is at (1·3+2)·4+1 = 21 in the VAE layout and (2·2+1)·4+1 = 21
        // in the DiT layout; (c=1, f=0) moves from 12 to 4, (c=0, f=1) from 4 to 8.
        assert_eq!((d[21], d[4], d[8]), (z[21], z[12], z[4]));
        assert_eq!(dit_to_vae(&d, 0, dims), z);
        let frames = vec![vec![Vec3::new(0.0, 0.5, 1.0); 4]; 3];
        let t = clip_tensor(&frames);
        assert_eq!(encoder_input(&t)[12..14], [0.0, 0.0]);
        assert_eq!(tensor_clip(&t, 3, 4, 2.0)[2][3], Vec3::new(0.0, 1.0, 2.0));
    }

    #[test]
    fn nfsd_refuses_the_terminal_timestep() {
        let v = [0.5f32; 4];
        assert!(nfsd_residual(&v, [&v, &v, &v], 999, 0.0, 100.0).is_none());
        let g = nfsd_residual(&v, [&v, &v, &v], 500, 0.1, 100.0).unwrap_or_default();
        assert!(g.iter().all(|x| *x == 0.0), "equal predictions give no NFSD gradient at t ≥ 200");
    }
}
