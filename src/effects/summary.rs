//! The key values of a preset as (key, value) text pairs, for `splat-weather effects NAME`.
//! Keys are the dotted paths to edit in the `.weather.ron` file; values carry their units.

use glam::Vec3;

use super::preset::{EffectPreset, EmissionRate};
use crate::sim::MaterialKind;

/// `(x, y, z)` with the shortest exact float text.
fn vec3(v: Vec3) -> String {
    format!("({}, {}, {})", v.x, v.y, v.z)
}

impl EffectPreset {
    /// The values a user wants to see when choosing or tuning an effect, in file order.
    pub fn key_values(&self) -> Vec<(String, String)> {
        let m = &self.material;
        let e = &self.emitter;
        let a = &self.appearance;
        let c = &self.collision;
        let mut out: Vec<(&str, String)> = vec![
            ("description", self.description.clone()),
            ("material.kind", m.kind.label().to_owned()),
            (
                "material.youngs_modulus_scale",
                format!("{} (E = {:e} Pa)", m.youngs_modulus_scale, m.youngs_modulus_scale * 1e6),
            ),
            ("material.poisson_ratio", m.poisson_ratio.to_string()),
            ("material.density", format!("{} kg/m³", m.density)),
        ];
        match m.kind {
            MaterialKind::Snow => {
                out.push(("material.hardening", m.hardening.to_string()));
                out.push((
                    "material.critical_compression/stretch",
                    format!("θc = {}, θs = {}", m.critical_compression, m.critical_stretch),
                ));
            }
            MaterialKind::Sand => out.push(("material.friction_angle_deg", format!("{}°", m.friction_angle_deg))),
            MaterialKind::Water | MaterialKind::Stationary => {}
        }
        out.extend([
            ("emitter.mode", e.mode.label().to_owned()),
            ("emitter.region", format!("{} – {} sim units", vec3(e.region.min), vec3(e.region.max))),
            (
                "emitter.rate",
                match e.rate {
                    EmissionRate::Density(d) => {
                        format!(
                            "{d} particles per second per scene unit² of ground ({:.3} per unit² per batch)",
                            self.mean_batch_size(1.0)
                        )
                    }
                    EmissionRate::PerBatch(n) => format!("{n} particles per batch, whatever the scene's size"),
                },
            ),
            ("emitter.interval_frames", format!("{} ({} batches)", e.interval_frames, self.batch_count())),
            ("emitter.initial_velocity", format!("{} units/s", vec3(e.initial_velocity))),
            ("emitter.velocity_variation", format!("±{} units/s, per particle", vec3(e.velocity_variation))),
            ("gravity", format!("{} units/s²", vec3(self.gravity))),
            ("grid_resolution", format!("{0}³", self.grid_resolution)),
            ("frames", format!("{} × {} s = {} s simulated", self.frames, self.frame_dt, self.simulated_seconds())),
            ("freeze", format!("{} (threshold {} units/frame)", self.freeze.rule.label(), self.freeze.threshold)),
            ("appearance.active", active_look(self)),
        ]);
        if a.edge_fade > 0.0 {
            out.push(("appearance.edge_fade", format!("{} box units at the walls, top and bare ground", a.edge_fade)));
        }
        if c.accumulate {
            out.push((
                "appearance.collided",
                format!(
                    "scale {}, opacity {}, colour {}, offset {} from the surface",
                    vec3(a.collided.scale),
                    a.collided.opacity,
                    vec3(a.collided.color),
                    a.collided.surface_offset
                ),
            ));
        }
        if let Some(clones) = &a.clones {
            out.push((
                "appearance.clones",
                format!(
                    "{} per particle at +U({}, {}) per axis, scale {}, opacity {}",
                    clones.count_per_particle,
                    clones.offset_min,
                    clones.offset_max,
                    vec3(clones.scale),
                    clones.opacity
                ),
            ));
        }
        let mut handling = vec![if c.accumulate {
            "snapped to the surface and accumulated".to_owned()
        } else {
            "not accumulated".to_owned()
        }];
        if c.flatten {
            handling.push(format!("flattened ×{} along the normal", a.collided.anisotropy));
        }
        if let Some(w) = &c.wetness {
            handling.push(format!(
                "wetness grid {}³ (deposit {}, kernel radius {} cells, decay ×{} every {} frames, darkening ≤ {})",
                w.resolution, w.deposit, w.kernel_radius, w.decay_rate, w.decay_interval_frames, w.darkening
            ));
        }
        if let Some(c) = &c.cover {
            handling.push(format!(
                "snow cover grid {}³ (full after {} s of snowfall, kernel radius {} cells, melts ×{} per {} frames \
                 without snowfall, up-facing surfaces whiten ≤ {} towards {})",
                c.resolution,
                c.full_seconds,
                c.kernel_radius,
                c.melt_rate,
                c.melt_interval_frames,
                c.strength,
                vec3(c.color)
            ));
        }
        out.push(("collision", handling.join("; ")));
        out.push(("bake.prompt_template", self.bake.prompt_template.clone()));
        out.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
    }
}

/// The look of moving particles in one line.
fn active_look(p: &EffectPreset) -> String {
    let a = &p.appearance.active;
    let mut parts =
        vec![format!("scale {} scene units, opacity {}, colour {}", vec3(a.scale), a.opacity, vec3(a.color))];
    if a.size_variation > 0.0 {
        parts.push(format!("size × exp({}·N(0,1))", a.size_variation));
    }
    if a.opacity_variation > 0.0 {
        parts.push(format!("opacity × U({}, 1)", 1.0 - a.opacity_variation));
    }
    if a.spin > 0.0 {
        parts.push(format!("tumbling at {} rad/s × U(0.5, 1.5)", a.spin));
    }
    if a.streak > 0.0 {
        parts.push(format!("streaks over {} frames of motion", a.streak));
    }
    if a.warmup_frames > 0 {
        parts.push(format!("fades in over {} frames", a.warmup_frames));
    }
    parts.join(", ")
}
