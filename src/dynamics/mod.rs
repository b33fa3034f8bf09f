//! Neural dynamics: the small networks that refine the simulated weather (the paper's
//! "neural dynamics", §3.3 and supplement §8.1), their inputs, the recurrent update of the
//! particles, the optimiser, and playing a trained ("baked") set of networks over a run.
//!
//! | file | what |
//! |---|---|
//! | [`mlp`] | the batched MLP (backbone + zero-initialised heads), forward and backward |
//! | [`embedding`] | Fourier features of positions and velocities, the time embedding |
//! | [`model`] | [`NeuralDynamics`]: both networks, their inputs, the ablation switches |
//! | [`quat`] | quaternion product, normalisation and axis-angle step with their VJPs |
//! | [`recurrence`] | the per-frame update of active and collided particles, regularisers, backward |
//! | [`draw`] | the weather Gaussians of a frame from the states, and their gradient back |
//! | [`optim`] | Adam and the cosine learning-rate schedule |
//! | [`playback`] | baked networks played over a simulated run, frame by frame |
//! | `gpu`, `gpu_encode` | (feature `gpu`) the MLP and the encoding of its input rows as WGSL kernels, tested against the CPU |
//! | `gpu_recurrence` | (feature `gpu`) the active particles' recurrence on the resident GPU particles, drawn in place |
//!
//! Everything is f32, batched over particles, parallel (rayon) and deterministic: the same
//! inputs give the same bits on any thread count.

pub mod draw;
pub mod embedding;
#[cfg(feature = "gpu")]
pub mod gpu;
#[cfg(all(test, feature = "gpu"))]
mod gpu_chain_tests;
#[cfg(feature = "gpu")]
pub mod gpu_encode;
#[cfg(feature = "gpu")]
pub mod gpu_recurrence;
pub mod mlp;
pub mod model;
pub mod optim;
pub mod playback;
pub mod quat;
pub mod recurrence;

#[cfg(feature = "gpu")]
pub use gpu_recurrence::GpuRecurrence;
pub use model::{DynamicsConfig, DynamicsGrad, NeuralDynamics, ParticleClass, ParticleNetwork};
pub use optim::{Adam, AdamSettings, CosineSchedule};
pub use playback::BakedPlayback;
pub use recurrence::{
    ActiveState, ActiveStateGrad, AppearanceDelta, BaseAppearance, CollidedState, DrawnGrad, Recurrence, StepLosses,
    StepWeights,
};
