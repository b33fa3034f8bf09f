//! The neural-dynamics MLP: `Linear(in, H) → ReLU → Linear(H, H) → ReLU`, then an appearance
//! head `Linear(H, 7)` and, for active particles, a motion head `Linear(H, 6)` (the authors'
//! `GaussianMatrices`). Heads start at zero, so an untrained network outputs exactly zero.
//!
//! Batched over particles, row-major (`[batch × features]`). Weights are stored as PyTorch
//! does, `[out × in]` (row `o` holds the weights into output `o`), so `y = x Wᵀ + b`.
//!
//! **Backward** (Z₁ = X W₁ᵀ + b₁, H₁ = relu(Z₁), Z₂ = H₁ W₂ᵀ + b₂, H₂ = relu(Z₂), Y = H₂ Wₕᵀ + bₕ):
//! `∂Wₕ = ∂Yᵀ H₂`, `∂bₕ = Σ ∂Y`, `∂Z₂ = (∂Y Wₕ) ⊙ [H₂ > 0]`, `∂W₂ = ∂Z₂ᵀ H₁`,
//! `∂Z₁ = (∂Z₂ W₂) ⊙ [H₁ > 0]`, `∂W₁ = ∂Z₁ᵀ X`, and `∂X = ∂Z₁ W₁` when asked for.
//!
//! **Speed and determinism.** Rows are cut into chunks of [`CHUNK_ROWS`]; chunks run in
//! parallel (rayon), each chunk's matrix products are single-threaded f32 GEMMs
//! (`matrixmultiply`, which picks AVX2/FMA kernels at run time), and the per-chunk weight
//! gradients are summed in chunk order — so the result does not depend on the thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rng::SplitMix64;

/// Rows per parallel chunk: large enough that the GEMM's packing of the weights is paid
/// rarely (at 1024 rows it took ~10 % of the time), small enough that the partial weight
/// gradients (one network's worth per chunk) stay a few MB and two cores stay busy.
pub const CHUNK_ROWS: usize = 4096;

/// Width of the appearance head: Δσ̃ (1), Δs̃ (3), Δc (3).
pub const APPEARANCE_OUTPUTS: usize = 7;
/// Width of the motion head: Δv (3), ω (3).
pub const MOTION_OUTPUTS: usize = 6;

/// A fully connected layer, PyTorch layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Linear {
    /// Output features.
    pub outputs: usize,
    /// Input features.
    pub inputs: usize,
    /// `outputs × inputs` weights, row-major.
    pub weight: Vec<f32>,
    /// `outputs` biases.
    pub bias: Vec<f32>,
}

impl Linear {
    /// All zeros (the heads' initialisation).
    pub fn zeros(inputs: usize, outputs: usize) -> Self {
        Self { outputs, inputs, weight: vec![0.0; inputs * outputs], bias: vec![0.0; outputs] }
    }

    /// PyTorch's default `nn.Linear` initialisation: weights and biases uniform in
    /// ±1/√inputs (Kaiming-uniform with a = √5).
    pub fn pytorch_default(inputs: usize, outputs: usize, rng: &mut SplitMix64) -> Self {
        let bound = 1.0 / (inputs as f32).sqrt();
        let mut draw = || rng.range_f32(-bound, bound);
        let weight = (0..inputs * outputs).map(|_| draw()).collect();
        let bias = (0..outputs).map(|_| draw()).collect();
        Self { outputs, inputs, weight, bias }
    }

    /// Whether the stored arrays have the sizes `outputs` and `inputs` imply.
    pub fn is_consistent(&self) -> bool {
        self.weight.len() == self.outputs * self.inputs && self.bias.len() == self.outputs
    }

    /// `out = x Wᵀ + b` for `rows` rows of `x`.
    fn forward(&self, x: &[f32], rows: usize, out: &mut [f32]) {
        for r in 0..rows {
            out[r * self.outputs..(r + 1) * self.outputs].copy_from_slice(&self.bias);
        }
        // SAFETY: x is rows × inputs, weight outputs × inputs (read transposed), out rows × outputs.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                self.inputs,
                self.outputs,
                1.0,
                x.as_ptr(),
                self.inputs as isize,
                1,
                self.weight.as_ptr(),
                1,
                self.inputs as isize,
                1.0,
                out.as_mut_ptr(),
                self.outputs as isize,
                1,
            );
        }
    }

    /// `dx (+)= dy W` for `rows` rows.
    fn backward_input(&self, dy: &[f32], rows: usize, dx: &mut [f32], accumulate: bool) {
        // SAFETY: dy is rows × outputs, weight outputs × inputs, dx rows × inputs.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                self.outputs,
                self.inputs,
                1.0,
                dy.as_ptr(),
                self.outputs as isize,
                1,
                self.weight.as_ptr(),
                self.inputs as isize,
                1,
                if accumulate { 1.0 } else { 0.0 },
                dx.as_mut_ptr(),
                self.inputs as isize,
                1,
            );
        }
    }

    /// `grad.weight += dyᵀ x`, `grad.bias += Σ dy` for `rows` rows.
    fn backward_weights(&self, x: &[f32], dy: &[f32], rows: usize, grad: &mut Linear) {
        // SAFETY: dy is rows × outputs (read transposed), x rows × inputs, grad outputs × inputs.
        unsafe {
            matrixmultiply::sgemm(
                self.outputs,
                rows,
                self.inputs,
                1.0,
                dy.as_ptr(),
                1,
                self.outputs as isize,
                x.as_ptr(),
                self.inputs as isize,
                1,
                1.0,
                grad.weight.as_mut_ptr(),
                self.inputs as isize,
                1,
            );
        }
        for r in 0..rows {
            for (b, d) in grad.bias.iter_mut().zip(&dy[r * self.outputs..(r + 1) * self.outputs]) {
                *b += d;
            }
        }
    }

    fn add(&mut self, other: &Linear) {
        self.weight.iter_mut().zip(&other.weight).for_each(|(a, b)| *a += b);
        self.bias.iter_mut().zip(&other.bias).for_each(|(a, b)| *a += b);
    }

    fn zeroed(&self) -> Self {
        Self::zeros(self.inputs, self.outputs)
    }
}

/// Backbone and heads of one network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mlp {
    /// `Linear(in, H)` then `Linear(H, H)`, each followed by ReLU.
    pub backbone: [Linear; 2],
    /// `Linear(H, 7)`: Δσ̃, Δs̃, Δc.
    pub appearance_head: Linear,
    /// `Linear(H, 6)`: Δv, ω (active particles with motion only).
    pub motion_head: Option<Linear>,
}

/// What a forward pass keeps for its backward pass.
#[derive(Debug, Clone, Default)]
pub struct Activations {
    /// Rows.
    pub rows: usize,
    /// The inputs, `rows × in`.
    pub input: Vec<f32>,
    /// After the first ReLU, `rows × H`.
    pub h1: Vec<f32>,
    /// After the second ReLU, `rows × H`.
    pub h2: Vec<f32>,
    /// Appearance head, `rows × 7`.
    pub appearance: Vec<f32>,
    /// Motion head, `rows × 6` (empty without one).
    pub motion: Vec<f32>,
}

impl Mlp {
    /// A network with PyTorch-initialised backbone and zero heads.
    pub fn new(inputs: usize, hidden: usize, motion: bool, rng: &mut SplitMix64) -> Self {
        let l1 = Linear::pytorch_default(inputs, hidden, rng);
        let l2 = Linear::pytorch_default(hidden, hidden, rng);
        Self {
            backbone: [l1, l2],
            appearance_head: Linear::zeros(hidden, APPEARANCE_OUTPUTS),
            motion_head: motion.then(|| Linear::zeros(hidden, MOTION_OUTPUTS)),
        }
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.backbone[0].inputs
    }

    /// Hidden width.
    pub fn hidden(&self) -> usize {
        self.backbone[0].outputs
    }

    /// The same shapes, all zero (a gradient accumulator).
    pub fn zeros_like(&self) -> Self {
        Self {
            backbone: [self.backbone[0].zeroed(), self.backbone[1].zeroed()],
            appearance_head: self.appearance_head.zeroed(),
            motion_head: self.motion_head.as_ref().map(Linear::zeroed),
        }
    }

    /// Every parameter tensor, in a fixed order (weights then bias, layer by layer).
    pub fn tensors(&self) -> Vec<&[f32]> {
        let mut out: Vec<&[f32]> = Vec::new();
        for l in self.layers() {
            out.push(&l.weight);
            out.push(&l.bias);
        }
        out
    }

    /// Every parameter tensor, mutable, in the order of [`Mlp::tensors`].
    pub fn tensors_mut(&mut self) -> Vec<&mut [f32]> {
        let mut out: Vec<&mut [f32]> = Vec::new();
        let [l1, l2] = &mut self.backbone;
        for l in [Some(l1), Some(l2), Some(&mut self.appearance_head), self.motion_head.as_mut()].into_iter().flatten()
        {
            out.push(&mut l.weight);
            out.push(&mut l.bias);
        }
        out
    }

    fn layers(&self) -> impl Iterator<Item = &Linear> {
        [Some(&self.backbone[0]), Some(&self.backbone[1]), Some(&self.appearance_head), self.motion_head.as_ref()]
            .into_iter()
            .flatten()
    }

    /// Adds `other` (same shapes) into `self`.
    pub fn add(&mut self, other: &Mlp) {
        self.backbone[0].add(&other.backbone[0]);
        self.backbone[1].add(&other.backbone[1]);
        self.appearance_head.add(&other.appearance_head);
        if let (Some(a), Some(b)) = (self.motion_head.as_mut(), other.motion_head.as_ref()) {
            a.add(b);
        }
    }

    /// Forward pass over `rows` rows of `input` (`rows × in`, consumed).
    pub fn forward(&self, input: Vec<f32>, rows: usize) -> Activations {
        let (nin, h) = (self.inputs(), self.hidden());
        debug_assert_eq!(input.len(), rows * nin);
        let mut acts = Activations {
            rows,
            h1: vec![0.0; rows * h],
            h2: vec![0.0; rows * h],
            appearance: vec![0.0; rows * APPEARANCE_OUTPUTS],
            motion: vec![0.0; if self.motion_head.is_some() { rows * MOTION_OUTPUTS } else { 0 }],
            input,
        };
        let Activations { input, h1, h2, appearance, motion, .. } = &mut acts;
        let mut motion_chunks: Vec<Option<&mut [f32]>> = if motion.is_empty() {
            (0..rows.div_ceil(CHUNK_ROWS)).map(|_| None).collect()
        } else {
            motion.chunks_mut(CHUNK_ROWS * MOTION_OUTPUTS).map(Some).collect()
        };
        input
            .par_chunks(CHUNK_ROWS * nin)
            .zip(h1.par_chunks_mut(CHUNK_ROWS * h))
            .zip(h2.par_chunks_mut(CHUNK_ROWS * h))
            .zip(appearance.par_chunks_mut(CHUNK_ROWS * APPEARANCE_OUTPUTS))
            .zip(motion_chunks.par_iter_mut())
            .for_each(|((((x, h1), h2), app), mot)| {
                let n = x.len() / nin;
                self.backbone[0].forward(x, n, h1);
                relu(h1);
                self.backbone[1].forward(h1, n, h2);
                relu(h2);
                self.appearance_head.forward(h2, n, app);
                if let (Some(head), Some(m)) = (&self.motion_head, mot.as_deref_mut()) {
                    head.forward(h2, n, m);
                }
            });
        acts
    }

    /// Backward pass: parameter gradients for the head gradients `d_appearance`
    /// (`rows × 7`) and `d_motion` (`rows × 6`, empty without a motion head), and the
    /// input gradient when `want_input` is set.
    pub fn backward(
        &self,
        acts: &Activations,
        d_appearance: &[f32],
        d_motion: &[f32],
        want_input: bool,
    ) -> (Mlp, Option<Vec<f32>>) {
        let (nin, h, rows) = (self.inputs(), self.hidden(), acts.rows);
        let motion_width = if self.motion_head.is_some() && !d_motion.is_empty() { MOTION_OUTPUTS } else { 0 };
        let chunks = rows.div_ceil(CHUNK_ROWS);
        let mut d_input = want_input.then(|| vec![0.0f32; rows * nin]);
        let mut d_input_chunks: Vec<Option<&mut [f32]>> = match d_input.as_mut() {
            Some(d) => d.chunks_mut(CHUNK_ROWS * nin).map(Some).collect(),
            None => (0..chunks).map(|_| None).collect(),
        };
        let partials: Vec<Mlp> = d_input_chunks
            .par_iter_mut()
            .enumerate()
            .map(|(c, dx)| {
                let (r0, r1) = (c * CHUNK_ROWS, ((c + 1) * CHUNK_ROWS).min(rows));
                let n = r1 - r0;
                let x = &acts.input[r0 * nin..r1 * nin];
                let h1 = &acts.h1[r0 * h..r1 * h];
                let h2 = &acts.h2[r0 * h..r1 * h];
                let dapp = &d_appearance[r0 * APPEARANCE_OUTPUTS..r1 * APPEARANCE_OUTPUTS];
                let mut grad = self.zeros_like();
                let mut dz2 = vec![0.0f32; n * h];
                self.appearance_head.backward_weights(h2, dapp, n, &mut grad.appearance_head);
                self.appearance_head.backward_input(dapp, n, &mut dz2, false);
                if motion_width > 0
                    && let (Some(head), Some(g)) = (&self.motion_head, grad.motion_head.as_mut())
                {
                    let dm = &d_motion[r0 * MOTION_OUTPUTS..r1 * MOTION_OUTPUTS];
                    head.backward_weights(h2, dm, n, g);
                    head.backward_input(dm, n, &mut dz2, true);
                }
                relu_backward(&mut dz2, h2);
                self.backbone[1].backward_weights(h1, &dz2, n, &mut grad.backbone[1]);
                let mut dz1 = vec![0.0f32; n * h];
                self.backbone[1].backward_input(&dz2, n, &mut dz1, false);
                relu_backward(&mut dz1, h1);
                self.backbone[0].backward_weights(x, &dz1, n, &mut grad.backbone[0]);
                if let Some(dx) = dx.as_deref_mut() {
                    self.backbone[0].backward_input(&dz1, n, dx, false);
                }
                grad
            })
            .collect();
        let mut total = self.zeros_like();
        for p in &partials {
            total.add(p);
        }
        (total, d_input)
    }
}

fn relu(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = x.max(0.0));
}

/// `d ⊙= [activation > 0]`.
fn relu_backward(d: &mut [f32], activation: &[f32]) {
    d.iter_mut().zip(activation).for_each(|(g, a)| {
        if *a <= 0.0 {
            *g = 0.0;
        }
    });
}
