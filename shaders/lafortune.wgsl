// The isotropic Lafortune model, shared by every kernel (prepended to each stage's
// source). Mirrors src/lafortune.rs: model_and_gradient and model.

const MAX_PARAMS: u32 = 10u;
// Lobes per BRDF, fixed per pipeline so the loops unroll and the arrays stay in registers.
override LOBES: u32 = 1u;
const INV_PI: f32 = 0.318309886183790671;

struct SampleGeometry {
    cos_i: f32,
    cos_o: f32,
    cos_io: f32,
}

// f_r cos_i of one channel and its gradient; p = [rho_d, cxy_1, cz_1, n_1, ...].
// A lobe whose base is not positive is clamped to zero, and so is its gradient.
fn model_and_gradient(p: ptr<function, array<f32, 10>>, g: SampleGeometry, grad: ptr<function, array<f32, 10>>) -> f32 {
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let normal = g.cos_i * g.cos_o;
    var f = (*p)[0] * INV_PI;
    (*grad)[0] = g.cos_i * INV_PI;
    for (var k = 0u; k < LOBES; k++) {
        let cxy = (*p)[1u + 3u * k];
        let cz = (*p)[2u + 3u * k];
        let n = (*p)[3u + 3u * k];
        let base = cxy * tangential + cz * normal;
        if (base > 0.0) {
            let ln_base = log(base);
            let lobe = exp(n * ln_base);
            let dlobe_dbase = n * lobe / base;
            f += lobe;
            (*grad)[1u + 3u * k] = g.cos_i * dlobe_dbase * tangential;
            (*grad)[2u + 3u * k] = g.cos_i * dlobe_dbase * normal;
            (*grad)[3u + 3u * k] = g.cos_i * lobe * ln_base;
        } else {
            (*grad)[1u + 3u * k] = 0.0;
            (*grad)[2u + 3u * k] = 0.0;
            (*grad)[3u + 3u * k] = 0.0;
        }
    }
    return f * g.cos_i;
}

// f_r cos_i of one channel.
fn model(p: ptr<function, array<f32, 10>>, g: SampleGeometry) -> f32 {
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let normal = g.cos_i * g.cos_o;
    var f = (*p)[0] * INV_PI;
    for (var k = 0u; k < LOBES; k++) {
        let base = (*p)[1u + 3u * k] * tangential + (*p)[2u + 3u * k] * normal;
        if (base > 0.0) {
            f += exp((*p)[3u + 3u * k] * log(base));
        }
    }
    return f * g.cos_i;
}

// One sample as uploaded: the local geometry and r per channel (src/gpu/layout.rs).
struct Sample {
    cos_i: f32,
    cos_o: f32,
    cos_io: f32,
    r: f32,
    g: f32,
    b: f32,
}

fn sample_value(s: Sample, channel: u32) -> f32 {
    switch channel {
        case 0u: { return s.r; }
        case 1u: { return s.g; }
        default: { return s.b; }
    }
}
