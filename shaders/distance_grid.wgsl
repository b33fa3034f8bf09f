//! The distance grid's sampling kernel (`sim::gpu::GpuDistanceGrid::sample`): φ and ∇φ at
//! each point, written as (∇φ, φ); the sampling itself is `distance_sample.wgsl`.

@group(0) @binding(0) var<uniform> dist_info: GridInfo;
@group(0) @binding(1) var<storage, read> dist_values: array<f32>;
@group(0) @binding(2) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> samples: array<vec4<f32>>;

@compute @workgroup_size(64)
fn sample(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= dist_info.count {
        return;
    }
    samples[id.x] = sample_distance(points[id.x].xyz);
}
