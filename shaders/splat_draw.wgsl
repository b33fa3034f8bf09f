//! Draws depth-sorted 2D splats as instanced screen-space quads, back to front, with
//! premultiplied "over" blending (Porter & Duff 1984): dst ← src + (1 − α_src)·dst.
//!
//! Instance k draws splat `order[k]` as a 4-vertex triangle strip covering the square
//! mean ± extent (at most 3σ of the major axis, in pixels, less for faint splats: every pixel
//! whose alpha passes the 1/255 test is inside), at the splat centre's reverse-z depth, so
//! the fixed-function depth test (GreaterEqual, no depth write) hides splats behind opaque
//! meshes. Culled splats (extent 0) collapse to a degenerate quad.
//!
//! Per fragment, at pixel centre p (pixel (i, j) is sampled at (i + ½, j + ½), as on the CPU):
//!
//! ```text
//! d = μ − p,  power = −½(A dx² + C dy²) − B dx dy;  discard if power > 0
//! α = min(MAX_ALPHA, opacity · exp(power));  discard if α < ALPHA_THRESHOLD
//! out = (α·c, α)
//! ```
//!
//! which, blended back to front over the cleared target, is the CPU's front-to-back sum
//! C = Σ cᵢ αᵢ Πⱼ<ᵢ (1 − αⱼ) + T·background (`crate::render::raster`), without its early stop at
//! transmittance 1e-4.



@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> order: array<u32>;


struct VertexOut {
    @builtin(position) position: vec4<f32>,
    @location(0) @interpolate(flat) center: vec2<f32>,
    @location(1) @interpolate(flat) conic_opacity: vec4<f32>,
    @location(2) @interpolate(flat) color: vec3<f32>,
}

@vertex
fn vertex(@builtin(vertex_index) vertex_index: u32, @builtin(instance_index) instance: u32) -> VertexOut {
    var out: VertexOut;
    let s = splats[order[instance]];
    let extent = s.center_radius.z;
    if extent <= 0.0 {
        // Outside the clip volume: nothing is rasterised.
        out.position = vec4<f32>(0.0, 0.0, 2.0, 1.0);
        return out;
    }
    let corner = vec2<f32>(f32(vertex_index & 1u), f32(vertex_index >> 1u)) * 2.0 - 1.0;
    let pixel = s.center_radius.xy + corner * extent;
    let size = view.image.xy;
    let ndc = vec2<f32>(pixel.x / size.x * 2.0 - 1.0, 1.0 - pixel.y / size.y * 2.0);
    out.position = vec4<f32>(ndc, s.center_radius.w, 1.0);
    out.center = s.center_radius.xy;
    out.conic_opacity = s.conic_opacity;
    out.color = s.color.rgb;
    return out;
}

@fragment
fn fragment(in: VertexOut) -> @location(0) vec4<f32> {
    let p = in.position.xy - view.viewport.xy;
    let d = in.center - p;
    let conic = in.conic_opacity.xyz;
    let power = -0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) - conic.y * d.x * d.y;
    if power > 0.0 {
        discard;
    }
    let alpha = min(MAX_ALPHA, in.conic_opacity.w * exp(power));
    if alpha < ALPHA_THRESHOLD {
        discard;
    }
    return vec4<f32>(in.color * alpha, alpha);
}
