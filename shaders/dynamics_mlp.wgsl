// Neural-dynamics inference (CPU twin: `dynamics::mlp::Mlp::forward`): per row x (one
// particle's features),
//   h1 = relu(W1 x + b1),  h2 = relu(W2 h1 + b2),  app = Wa h2 + ba,  mot = Wm h2 + bm,
// weights row-major [out × in] as PyTorch stores them, all layers in one array at the offsets
// of `Shape`. One thread per row; the hidden activations live in private arrays of at most
// MAX_HIDDEN. Output row: the 7 appearance outputs, then the 6 motion outputs (zero without a
// motion head).

struct Shape {
    rows: u32,
    inputs: u32,
    hidden: u32,
    motion: u32,
    w1: u32,
    b1: u32,
    w2: u32,
    b2: u32,
    wa: u32,
    ba: u32,
    wm: u32,
    bm: u32,
}

@group(0) @binding(0) var<uniform> shape: Shape;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> features: array<f32>;
@group(0) @binding(3) var<storage, read_write> outputs: array<f32>;

const MAX_HIDDEN: u32 = 256u;
const APPEARANCE: u32 = 7u;
const MOTION: u32 = 6u;
const OUT: u32 = 13u;

@compute @workgroup_size(64)
fn mlp(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    let h = shape.hidden;
    for (var r = gid.x; r < shape.rows; r += stride) {
        var h1: array<f32, MAX_HIDDEN>;
        var h2: array<f32, MAX_HIDDEN>;
        let x0 = r * shape.inputs;
        for (var o = 0u; o < h; o++) {
            var z = weights[shape.b1 + o];
            let w = shape.w1 + o * shape.inputs;
            for (var i = 0u; i < shape.inputs; i++) {
                z += weights[w + i] * features[x0 + i];
            }
            h1[o] = max(z, 0.0);
        }
        for (var o = 0u; o < h; o++) {
            var z = weights[shape.b2 + o];
            let w = shape.w2 + o * h;
            for (var i = 0u; i < h; i++) {
                z += weights[w + i] * h1[i];
            }
            h2[o] = max(z, 0.0);
        }
        let y0 = r * OUT;
        for (var o = 0u; o < APPEARANCE; o++) {
            var z = weights[shape.ba + o];
            let w = shape.wa + o * h;
            for (var i = 0u; i < h; i++) {
                z += weights[w + i] * h2[i];
            }
            outputs[y0 + o] = z;
        }
        for (var o = 0u; o < MOTION; o++) {
            var z = 0.0;
            if shape.motion != 0u {
                z = weights[shape.bm + o];
                let w = shape.wm + o * h;
                for (var i = 0u; i < h; i++) {
                    z += weights[w + i] * h2[i];
                }
            }
            outputs[y0 + APPEARANCE + o] = z;
        }
    }
}
