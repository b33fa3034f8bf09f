//! The neural dynamics against independent truth: the MLP's backward and the whole recurrent
//! clip (embeddings, heads, axis-angle rotation, appearance, regularisers, back-propagation
//! through time) against central finite differences; zero heads reproduce the simulation
//! exactly; the detached gradient equals the full one on a single step.

use bevy_splat_weather::dynamics::mlp::Mlp;
use bevy_splat_weather::dynamics::{
    ActiveState, AppearanceDelta, BaseAppearance, CollidedState, DrawnGrad, DynamicsConfig, NeuralDynamics, Recurrence,
    StepWeights,
};
use bevy_splat_weather::effects::look::WeatherSplat;
use bevy_splat_weather::glam::{Quat, Vec3, Vec4};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::frame::SimFrame;

fn randomise(mlp: &mut Mlp, rng: &mut SplitMix64, scale: f32) {
    for t in mlp.tensors_mut() {
        t.iter_mut().for_each(|v| *v = rng.range_f32(-scale, scale));
    }
}

fn dot32(u: &[f32], v: &[f32]) -> f64 {
    u.iter().zip(v).map(|(p, q)| f64::from(*p) * f64::from(*q)).sum()
}

/// A ReLU network's loss is piecewise smooth: finite differences are compared on a small
/// batch, where no pre-activation lies within the step of a kink.
#[test]
fn mlp_backward_matches_finite_differences() {
    let mut rng = SplitMix64::new(1);
    let mut mlp = Mlp::new(9, 16, true, &mut rng);
    randomise(&mut mlp, &mut rng, 0.5);
    let rows = 4;
    let input: Vec<f32> = (0..rows * 9).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let wa: Vec<f32> = (0..rows * 7).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let wm: Vec<f32> = (0..rows * 6).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let loss = |m: &Mlp, x: &[f32]| {
        let a = m.forward(x.to_vec(), rows);
        dot32(&a.appearance, &wa) + dot32(&a.motion, &wm)
    };
    let acts = mlp.forward(input.clone(), rows);
    let (grad, dx) = mlp.backward(&acts, &wa, &wm, true);
    let dx = dx.expect("input gradient");
    let h = 1e-3f32;
    for (t, g) in grad.tensors().iter().enumerate() {
        for k in 0..g.len() {
            let (mut plus, mut minus) = (mlp.clone(), mlp.clone());
            plus.tensors_mut()[t][k] += h;
            minus.tensors_mut()[t][k] -= h;
            let fd = (loss(&plus, &input) - loss(&minus, &input)) / (2.0 * f64::from(h));
            assert!((fd - f64::from(g[k])).abs() < 1e-3 * (1.0 + fd.abs()), "tensor {t}[{k}]: {fd} vs {}", g[k]);
        }
    }
    for k in 0..rows * 9 {
        let (mut plus, mut minus) = (input.clone(), input.clone());
        plus[k] += h;
        minus[k] -= h;
        let fd = (loss(&mlp, &plus) - loss(&mlp, &minus)) / (2.0 * f64::from(h));
        assert!((fd - f64::from(dx[k])).abs() < 1e-3 * (1.0 + fd.abs()), "input {k}: {fd} vs {}", dx[k]);
    }
}

/// The chunked, parallel batch gradient equals the sum of one-row gradients (linearity of
/// the gradient over the batch), and the input gradient is per row.
#[test]
fn batched_gradient_is_the_sum_of_per_row_gradients() {
    let mut rng = SplitMix64::new(12);
    let mut mlp = Mlp::new(11, 24, true, &mut rng);
    randomise(&mut mlp, &mut rng, 0.4);
    let rows = 9000; // three chunks of 4096
    let input: Vec<f32> = (0..rows * 11).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let wa: Vec<f32> = (0..rows * 7).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let wm: Vec<f32> = (0..rows * 6).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let acts = mlp.forward(input.clone(), rows);
    let (grad, dx) = mlp.backward(&acts, &wa, &wm, true);
    let dx = dx.expect("input gradient");
    let mut sums: Vec<Vec<f64>> = grad.tensors().iter().map(|t| vec![0.0; t.len()]).collect();
    for r in (0..rows).step_by(1) {
        let one = mlp.forward(input[r * 11..(r + 1) * 11].to_vec(), 1);
        let (g, d) = mlp.backward(&one, &wa[r * 7..(r + 1) * 7], &wm[r * 6..(r + 1) * 6], true);
        for (s, t) in sums.iter_mut().zip(g.tensors()) {
            s.iter_mut().zip(t).for_each(|(a, b)| *a += f64::from(*b));
        }
        let d = d.expect("input gradient");
        for k in 0..11 {
            assert!((d[k] - dx[r * 11 + k]).abs() <= 1e-6 * (1.0 + d[k].abs()), "row {r} input {k}");
        }
    }
    for (s, t) in sums.iter().zip(grad.tensors()) {
        for (a, b) in s.iter().zip(t) {
            assert!((a - f64::from(*b)).abs() < 1e-4 * (1.0 + a.abs()), "{a} vs {b}");
        }
    }
}

#[test]
fn mlp_gradients_have_the_same_bits_on_one_and_two_threads() {
    let mut rng = SplitMix64::new(2);
    let mut mlp = Mlp::new(47, 128, true, &mut rng);
    randomise(&mut mlp, &mut rng, 0.2);
    let rows = 5000;
    let input: Vec<f32> = (0..rows * 47).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let da: Vec<f32> = (0..rows * 7).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let dm: Vec<f32> = (0..rows * 6).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let acts = mlp.forward(input.clone(), rows);
            mlp.backward(&acts, &da, &dm, true)
        })
    };
    assert_eq!(run(1), run(2));
}

fn recurrence() -> Recurrence {
    let frame =
        SimFrame::from_parts(Quat::from_rotation_y(0.3), Vec3::new(0.1, -0.2, 0.3), 0.4, Vec3::new(0.5, 0.05, 0.5))
            .expect("frame");
    Recurrence {
        frame,
        frame_dt: 0.004,
        active: BaseAppearance {
            opacity: 0.8,
            log_scale: Vec3::splat(0.009f32.ln()),
            color: Vec3::new(0.5, 0.45, 0.55),
        },
        collided: BaseAppearance { opacity: 0.7, log_scale: Vec3::new(-4.0, -4.2, -5.0), color: Vec3::splat(0.5) },
    }
}

/// The warm-up of the tests' physics look.
fn ramp(t: u32) -> f32 {
    (t as f32 / 250.0).min(1.0)
}

/// How the physics draws an active state's particle at frame t.
fn phys_active(r: &Recurrence, s: &ActiveState, t: u32) -> WeatherSplat {
    WeatherSplat {
        position: s.sim_position,
        log_scale: r.active.log_scale,
        rotation: s.sim_rotation,
        opacity: r.active.opacity * ramp(t),
        color: r.active.color,
    }
}

/// How the physics draws a collided particle.
fn phys_collided(r: &Recurrence, s: &CollidedState) -> WeatherSplat {
    WeatherSplat {
        position: s.position,
        log_scale: r.collided.log_scale,
        rotation: s.rotation,
        opacity: r.collided.opacity,
        color: r.collided.color,
    }
}

fn draw_active(r: &Recurrence, s: &ActiveState, t: u32) -> WeatherSplat {
    r.draw(&phys_active(r, s, t), s.offset, s.spin, &s.delta)
}

fn draw_collided(r: &Recurrence, s: &CollidedState) -> WeatherSplat {
    r.draw(&phys_collided(r, s), Vec3::ZERO, Vec4::W, &s.delta)
}

/// Particles following smooth simulated paths with a slowly turning simulated rotation.
fn sim_at(i: usize, t: u32) -> (Vec3, Quat) {
    let (i, t) = (i as f32, t as f32);
    let p = Vec3::new(0.3 * i + 0.01 * t, 1.0 - 0.02 * t + 0.1 * i, -0.2 * i + 0.005 * t * t * 0.01);
    (p, Quat::from_rotation_z(0.01 * t + 0.3 * i) * Quat::from_rotation_x(0.2 * i))
}

/// A linear functional of everything drawn plus the weighted regularisers over a clip of
/// `frames` frames from `t0`, and its gradient by the recurrence's backward pass.
struct Clip {
    weights: Vec<Vec<DrawnGrad>>,
    collided_weights: Vec<Vec<DrawnGrad>>,
    reg: StepWeights,
    t0: u32,
    frames: u32,
    n: usize,
}

fn random_drawn(rng: &mut SplitMix64) -> DrawnGrad {
    let mut v = || Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0));
    let (position, log_scale, color) = (v(), v(), v());
    let r = v();
    DrawnGrad { position, log_scale, rotation: Vec4::new(r.x, r.y, r.z, 0.5), opacity: 0.7, color }
}

fn dot(g: &DrawnGrad, s: &WeatherSplat) -> f64 {
    let q = Vec4::from(s.rotation);
    f64::from(g.position.dot(s.position))
        + f64::from(g.log_scale.dot(s.log_scale))
        + f64::from(g.rotation.dot(q))
        + f64::from(g.opacity * s.opacity)
        + f64::from(g.color.dot(s.color))
}

impl Clip {
    fn new(n: usize, t0: u32, frames: u32, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let weights = (0..frames).map(|_| (0..n).map(|_| random_drawn(&mut rng)).collect()).collect();
        let collided_weights = (0..frames).map(|_| (0..n).map(|_| random_drawn(&mut rng)).collect()).collect();
        let reg = StepWeights { position: 3.0, velocity: 0.5, rotation: 2.0, opacity: 0.7, scale: 1.1, color: 1.3 };
        Self { weights, collided_weights, reg, t0, frames, n }
    }

    fn start(&self, r: &Recurrence) -> (Vec<ActiveState>, Vec<CollidedState>) {
        let active = (0..self.n)
            .map(|i| {
                let (p, q) = sim_at(i, self.t0 - 1);
                let (pp, _) = sim_at(i, self.t0 - 2);
                ActiveState::fresh(p, q, r.frame.vector_to_sim(p - pp))
            })
            .collect();
        let collided = (0..self.n)
            .map(|i| CollidedState {
                position: Vec3::new(0.2 * i as f32, 0.0, 0.1),
                rotation: Quat::from_rotation_y(0.4 * i as f32),
                delta: AppearanceDelta::default(),
            })
            .collect();
        (active, collided)
    }

    fn loss(&self, r: &Recurrence, d: &NeuralDynamics) -> f64 {
        let (mut active, mut collided) = self.start(r);
        let mut total = 0.0;
        for k in 0..self.frames {
            let t = self.t0 + k;
            let sim: Vec<(Vec3, Quat)> = (0..self.n).map(|i| sim_at(i, t)).collect();
            let tape = r.step_active(d, t, active, &sim, true);
            let ctape = r.step_collided(d, t, collided, true);
            for (i, s) in tape.next.iter().enumerate() {
                total += dot(&self.weights[k as usize][i], &draw_active(r, s, t));
            }
            for (j, s) in ctape.next.iter().enumerate() {
                total += dot(&self.collided_weights[k as usize][j], &draw_collided(r, s));
            }
            let (l, c) = (tape.losses(d), ctape.losses());
            let w = &self.reg;
            total += f64::from(w.position) * l.position
                + f64::from(w.velocity) * l.velocity
                + f64::from(w.rotation) * l.rotation
                + f64::from(w.opacity) * (l.opacity + c.opacity)
                + f64::from(w.scale) * (l.scale + c.scale)
                + f64::from(w.color) * (l.color + c.color);
            active = tape.next;
            collided = ctape.next;
        }
        total
    }

    /// The gradient of [`Clip::loss`] (through time, or detached between frames).
    fn gradient(&self, r: &Recurrence, d: &NeuralDynamics, through_time: bool) -> Vec<Vec<f32>> {
        let (mut active, mut collided) = self.start(r);
        let mut tapes = Vec::new();
        for k in 0..self.frames {
            let t = self.t0 + k;
            let sim: Vec<(Vec3, Quat)> = (0..self.n).map(|i| sim_at(i, t)).collect();
            let tape = r.step_active(d, t, active, &sim, k % 2 == 0);
            let ctape = r.step_collided(d, t, collided, k % 2 == 1);
            active = tape.next.clone();
            collided = ctape.next.clone();
            tapes.push((tape, ctape));
        }
        let mut grad = d.zero_grad();
        let mut carry_a = vec![Default::default(); self.n];
        let mut carry_c = vec![AppearanceDelta::default(); self.n];
        for (k, (tape, ctape)) in tapes.iter().enumerate().rev() {
            let t = self.t0 + k as u32;
            let d_next: Vec<_> = (0..self.n)
                .map(|i| {
                    let s = &tape.next[i];
                    let (offset, spin, delta) =
                        r.draw_backward(&phys_active(r, s, t), s.spin, &s.delta, &self.weights[k][i]);
                    let mut g =
                        bevy_splat_weather::dynamics::ActiveStateGrad { offset, spin, delta, ..Default::default() };
                    let c: bevy_splat_weather::dynamics::ActiveStateGrad = carry_a[i];
                    g.offset += c.offset;
                    g.velocity += c.velocity;
                    g.spin += c.spin;
                    g.delta.opacity_logit += c.delta.opacity_logit;
                    g.delta.log_scale += c.delta.log_scale;
                    g.delta.color += c.delta.color;
                    g
                })
                .collect();
            let (ga, prev_a) = tape.backward(r, d, &d_next, &self.reg, through_time);
            let dc_next: Vec<AppearanceDelta> = (0..self.n)
                .map(|j| {
                    let s = &ctape.next[j];
                    let (_, _, g) =
                        r.draw_backward(&phys_collided(r, s), Vec4::W, &s.delta, &self.collided_weights[k][j]);
                    AppearanceDelta {
                        opacity_logit: g.opacity_logit + carry_c[j].opacity_logit,
                        log_scale: g.log_scale + carry_c[j].log_scale,
                        color: g.color + carry_c[j].color,
                    }
                })
                .collect();
            let (gc, prev_c) = ctape.backward(d, &dc_next, &self.reg, through_time);
            grad.active.add(&ga);
            grad.collided.add(&gc);
            if through_time {
                carry_a = prev_a.expect("through time");
                carry_c = prev_c.expect("through time");
            }
        }
        grad.tensors().iter().map(|t| t.to_vec()).collect()
    }
}

fn trained_dynamics(config: DynamicsConfig) -> NeuralDynamics {
    let mut d = NeuralDynamics::new(config, 5);
    let mut rng = SplitMix64::new(6);
    randomise(&mut d.active.mlp, &mut rng, 0.08);
    randomise(&mut d.collided.mlp, &mut rng, 0.08);
    d
}

/// Finite differences over a whole clip. The networks are narrow (16 hidden units) so that
/// few ReLU pre-activations exist and none lies within the step of its kink; the code path
/// is the one every width takes.
fn check_clip_gradient(config: DynamicsConfig, frames: u32) {
    let r = recurrence();
    let d = trained_dynamics(DynamicsConfig { hidden: 16, ..config });
    let clip = Clip::new(3, 40, frames, 7);
    let grads = clip.gradient(&r, &d, true);
    let h = 1e-3f32;
    let mut checked = 0;
    let base = clip.loss(&r, &d);
    let close = |fd: f64, an: f64| (fd - an).abs() < 2e-3 + 2e-2 * fd.abs().max(an.abs());
    for (t, g) in grads.iter().enumerate() {
        for k in [0, g.len() / 3, g.len() - 1] {
            let (mut plus, mut minus) = (d.clone(), d.clone());
            plus.tensors_mut()[t][k] += h;
            minus.tensors_mut()[t][k] -= h;
            let (lp, lm) = (clip.loss(&r, &plus), clip.loss(&r, &minus));
            let central = (lp - lm) / (2.0 * f64::from(h));
            let an = f64::from(g[k]);
            // A ReLU kink within the step makes the one-sided slopes differ; the analytic
            // gradient is then the slope of one side.
            let (right, left) = ((lp - base) / f64::from(h), (base - lm) / f64::from(h));
            let kink = !close(right, left);
            assert!(
                close(central, an) || (kink && (close(right, an) || close(left, an))),
                "tensor {t}[{k}]: finite difference {central} (left {left}, right {right}) vs analytic {an}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 3 * grads.len());
}

#[test]
fn clip_gradient_through_time_matches_finite_differences() {
    check_clip_gradient(DynamicsConfig::default(), 4);
}

#[test]
fn clip_gradient_matches_finite_differences_with_the_supplements_embeddings_and_without_motion() {
    check_clip_gradient(DynamicsConfig::supplement(), 3);
    check_clip_gradient(DynamicsConfig { motion: false, ..DynamicsConfig::default() }, 3);
    check_clip_gradient(DynamicsConfig { rotation: false, ..DynamicsConfig::default() }, 3);
}

#[test]
fn detached_and_through_time_gradients_agree_on_one_step_and_differ_on_a_clip() {
    let r = recurrence();
    let d = trained_dynamics(DynamicsConfig::default());
    let one = Clip::new(5, 40, 1, 8);
    assert_eq!(one.gradient(&r, &d, false), one.gradient(&r, &d, true));
    let clip = Clip::new(5, 40, 4, 8);
    assert_ne!(clip.gradient(&r, &d, false), clip.gradient(&r, &d, true));
}

#[test]
fn zero_heads_reproduce_the_simulation_exactly() {
    let r = recurrence();
    let d = NeuralDynamics::new(DynamicsConfig::default(), 3);
    let clip = Clip::new(4, 10, 6, 1);
    let (mut active, mut collided) = clip.start(&r);
    for k in 0..6 {
        let t = 10 + k;
        let sim: Vec<(Vec3, Quat)> = (0..4).map(|i| sim_at(i, t)).collect();
        let tape = r.step_active(&d, t, active, &sim, false);
        for (i, s) in tape.next.iter().enumerate() {
            let drawn = draw_active(&r, s, t);
            assert_eq!(drawn.position, sim[i].0);
            assert_eq!(drawn.rotation, sim[i].1);
            assert_eq!(drawn.opacity, 0.8 * ramp(t));
            assert_eq!(drawn.log_scale, r.active.log_scale);
            assert_eq!(drawn.color, r.active.color);
            assert_eq!(s.velocity, r.frame.vector_to_sim(sim[i].0 - sim_at(i, t - 1).0), "v = v^sim");
        }
        let ctape = r.step_collided(&d, t, collided, false);
        for s in &ctape.next {
            assert_eq!(draw_collided(&r, s).opacity, 0.7);
        }
        active = tape.next;
        collided = ctape.next;
    }
}
