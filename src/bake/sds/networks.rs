//! The export's four graphs as ONNX Runtime sessions, each checked against the manifest when
//! it is made: every input and output name (in order), dtype and shape must be what the
//! manifest declares (−1, the transformer's batch, must be dynamic in the graph too), so a
//! graph file from another export or a swapped file is refused at load with the graph, the
//! tensor, the manifest's declaration and the graph's.
//!
//! Calls take and return plain `f32`/`i64` slices in C order; every output's shape is checked
//! again after the run.

use std::borrow::Cow;

use ort::session::{Session, SessionInputValue};
use ort::value::{TensorElementType, TensorRef, ValueType};

use super::VideoSdsError;
use super::manifest::{CogVideoXExport, GraphSpec, TensorDtype, TensorSpec};
use super::runtime::{ExecutionProvider, OrtRuntime, RuntimeOptions};

/// One input of a graph call.
#[derive(Debug, Clone, Copy)]
pub enum GraphInput<'a> {
    /// A float32 tensor.
    F32(&'a [f32]),
    /// An int64 tensor.
    I64(&'a [i64]),
}

/// A graph's session with its manifest declaration.
pub struct GraphSession {
    spec: GraphSpec,
    session: Session,
    provider: ExecutionProvider,
    note: Option<String>,
}

impl std::fmt::Debug for GraphSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GraphSession").field("spec", &self.spec).field("provider", &self.provider).finish()
    }
}

fn dtype_name(t: &TensorElementType) -> String {
    match t {
        TensorElementType::Float32 => "float32".into(),
        TensorElementType::Int64 => "int64".into(),
        other => format!("{other:?}").to_lowercase(),
    }
}

impl GraphSession {
    /// Opens the graph of `spec` and checks its IO against it.
    pub fn open(spec: &GraphSpec, runtime: &OrtRuntime, options: &RuntimeOptions) -> Result<Self, VideoSdsError> {
        let (session, provider, note) = runtime.session(spec.role, &spec.path, options)?;
        let s = Self { spec: spec.clone(), session, provider, note };
        s.check_io()?;
        Ok(s)
    }

    fn io_error(&self, tensor: String, expected: String, found: String) -> VideoSdsError {
        VideoSdsError::GraphIo { graph: self.spec.role.into(), path: self.spec.path.clone(), tensor, expected, found }
    }

    fn check_io(&self) -> Result<(), VideoSdsError> {
        for (kind, outlets, want) in [
            ("input", self.session.inputs(), &self.spec.inputs),
            ("output", self.session.outputs(), &self.spec.outputs),
        ] {
            let names: Vec<&str> = outlets.iter().map(|o| o.name()).collect();
            let want_names: Vec<&str> = want.iter().map(|t| t.name.as_str()).collect();
            if names != want_names {
                return Err(self.io_error(format!("{kind}s"), format!("{want_names:?}"), format!("{names:?}")));
            }
            for (outlet, w) in outlets.iter().zip(want.iter()) {
                let tensor = format!("{kind} {}", w.name);
                let ValueType::Tensor { ty, shape, .. } = outlet.dtype() else {
                    return Err(self.io_error(tensor, "a tensor".into(), format!("{:?}", outlet.dtype())));
                };
                let dtype = match w.dtype {
                    TensorDtype::Float32 => TensorElementType::Float32,
                    TensorDtype::Int64 => TensorElementType::Int64,
                };
                if *ty != dtype {
                    return Err(self.io_error(format!("{tensor} dtype"), w.dtype.as_str().into(), dtype_name(ty)));
                }
                let dims: &[i64] = shape;
                if dims != w.shape.as_slice() {
                    return Err(self.io_error(
                        format!("{tensor} shape"),
                        format!("{:?}", w.shape),
                        format!("{dims:?}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The graph's declaration.
    pub fn spec(&self) -> &GraphSpec {
        &self.spec
    }

    /// Where it runs.
    pub fn provider(&self) -> ExecutionProvider {
        self.provider
    }

    /// Why it does not run on CUDA, when CUDA was asked for.
    pub fn note(&self) -> Option<&str> {
        self.note.as_deref()
    }

    /// Runs the graph on `inputs` (the manifest's order; −1 dimensions set to `batch`) and
    /// returns its float32 outputs in the manifest's order.
    pub fn run(&mut self, inputs: &[GraphInput<'_>], batch: usize) -> Result<Vec<Vec<f32>>, VideoSdsError> {
        let role = self.spec.role;
        let fail = |message: String| VideoSdsError::Run { graph: role.into(), message };
        let shape_of =
            |t: &TensorSpec| -> Vec<i64> { t.shape.iter().map(|&d| if d < 0 { batch as i64 } else { d }).collect() };
        if inputs.len() != self.spec.inputs.len() {
            return Err(fail(format!("{} inputs given, the graph takes {}", inputs.len(), self.spec.inputs.len())));
        }
        let mut values: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(inputs.len());
        for (input, spec) in inputs.iter().zip(&self.spec.inputs) {
            let shape = shape_of(spec);
            let want: i64 = shape.iter().product();
            let (len, value) = match (input, spec.dtype) {
                (GraphInput::F32(v), TensorDtype::Float32) => {
                    (v.len(), TensorRef::from_array_view((shape.clone(), *v)).map(SessionInputValue::from))
                }
                (GraphInput::I64(v), TensorDtype::Int64) => {
                    (v.len(), TensorRef::from_array_view((shape.clone(), *v)).map(SessionInputValue::from))
                }
                _ => {
                    return Err(fail(format!(
                        "input {}: wrong element type (the graph takes {})",
                        spec.name,
                        spec.dtype.as_str()
                    )));
                }
            };
            if len as i64 != want {
                return Err(fail(format!("input {}: {len} values given, shape {shape:?} takes {want}", spec.name)));
            }
            let value = value.map_err(|e| fail(format!("input {}: {e}", spec.name)))?;
            values.push((Cow::Owned(spec.name.clone()), value));
        }
        let outputs = self.session.run(values).map_err(|e| fail(e.to_string()))?;
        let mut out = Vec::with_capacity(self.spec.outputs.len());
        for spec in &self.spec.outputs {
            let value = outputs.get(&spec.name).ok_or_else(|| fail(format!("no output {}", spec.name)))?;
            let (shape, data) =
                value.try_extract_tensor::<f32>().map_err(|e| fail(format!("output {}: {e}", spec.name)))?;
            let want = shape_of(spec);
            let dims: &[i64] = shape;
            if dims != want.as_slice() {
                return Err(fail(format!("output {} has shape {dims:?}, expected {want:?}", spec.name)));
            }
            out.push(data.to_vec());
        }
        Ok(out)
    }
}

/// What the encoder gives: the posterior's mean and log-variance, [1, C, F', h, w].
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderOutput {
    /// The mean.
    pub mean: Vec<f32>,
    /// The log-variance (clamped to [−30, 20] by the graph, as diffusers does).
    pub logvar: Vec<f32>,
}

/// What the encoder VJP gives.
#[derive(Debug, Clone, PartialEq)]
pub struct VjpOutput {
    /// The forward's mean and log-variance (recomputed inside the graph).
    pub encoded: EncoderOutput,
    /// J_meanᵀ·cot_mean + J_logvarᵀ·cot_logvar, [1, 3, F, H, W] (w.r.t. the encoder's input).
    pub grad_frames: Vec<f32>,
}

/// The sessions of an export: the encoder and the transformer always, the VJP and the decoder
/// when the guidance needs them.
#[derive(Debug)]
pub struct CogVideoXNetworks {
    /// E.
    pub encoder: GraphSession,
    /// J_Eᵀ (latent SDS and NFSD).
    pub encoder_vjp: Option<GraphSession>,
    /// The DiT.
    pub transformer: GraphSession,
    /// D (image-space SDS).
    pub decoder: Option<GraphSession>,
}

fn missing(graph: &str, why: &str) -> VideoSdsError {
    VideoSdsError::Run { graph: graph.into(), message: format!("not loaded ({why})") }
}

impl CogVideoXNetworks {
    /// Opens the graphs of `export` (the VJP and decoder only when asked).
    pub fn open(
        export: &CogVideoXExport,
        runtime: &OrtRuntime,
        options: &RuntimeOptions,
        vjp: bool,
        decoder: bool,
    ) -> Result<Self, VideoSdsError> {
        Ok(Self {
            encoder: GraphSession::open(&export.encoder, runtime, options)?,
            encoder_vjp: vjp.then(|| GraphSession::open(&export.encoder_vjp, runtime, options)).transpose()?,
            transformer: GraphSession::open(&export.transformer, runtime, options)?,
            decoder: decoder.then(|| GraphSession::open(&export.decoder, runtime, options)).transpose()?,
        })
    }

    /// Every session, for notes and providers.
    pub fn sessions(&self) -> impl Iterator<Item = &GraphSession> {
        [Some(&self.encoder), self.encoder_vjp.as_ref(), Some(&self.transformer), self.decoder.as_ref()]
            .into_iter()
            .flatten()
    }

    /// E(frames), frames [1, 3, F, H, W] in [−1, 1].
    pub fn encode(&mut self, frames: &[f32]) -> Result<EncoderOutput, VideoSdsError> {
        let mut out = self.encoder.run(&[GraphInput::F32(frames)], 1)?.into_iter();
        let (mean, logvar) = (out.next().unwrap_or_default(), out.next().unwrap_or_default());
        Ok(EncoderOutput { mean, logvar })
    }

    /// J_Eᵀ at `frames` applied to the two cotangents.
    pub fn encoder_vjp(
        &mut self,
        frames: &[f32],
        cot_mean: &[f32],
        cot_logvar: &[f32],
    ) -> Result<VjpOutput, VideoSdsError> {
        let g = self.encoder_vjp.as_mut().ok_or_else(|| missing("vae_encoder_vjp", "image-space guidance"))?;
        let inputs = [GraphInput::F32(frames), GraphInput::F32(cot_mean), GraphInput::F32(cot_logvar)];
        let mut out = g.run(&inputs, 1)?.into_iter();
        let mut next = || out.next().unwrap_or_default();
        let (mean, logvar, grad_frames) = (next(), next(), next());
        Ok(VjpOutput { encoded: EncoderOutput { mean, logvar }, grad_frames })
    }

    /// v_pred for `batch` rows: latents [B, F', C, h, w], one timestep and one [L, D] text per row.
    pub fn transformer(&mut self, latents: &[f32], timesteps: &[i64], text: &[f32]) -> Result<Vec<f32>, VideoSdsError> {
        let batch = timesteps.len();
        let inputs = [GraphInput::F32(latents), GraphInput::I64(timesteps), GraphInput::F32(text)];
        Ok(self.transformer.run(&inputs, batch)?.into_iter().next().unwrap_or_default())
    }

    /// D(latents), latents [1, C, F', h, w] unscaled (z/k) → frames [1, 3, F, H, W] in ≈[−1, 1].
    pub fn decode(&mut self, latents: &[f32]) -> Result<Vec<f32>, VideoSdsError> {
        let g = self.decoder.as_mut().ok_or_else(|| missing("vae_decoder", "latent-space guidance"))?;
        Ok(g.run(&[GraphInput::F32(latents)], 1)?.into_iter().next().unwrap_or_default())
    }
}
