// The basis models, shared by every kernel (prepended to each stage's source): the
// isotropic Lafortune model, and with GGX the microfacet model [rho_d, f0, alpha].
// Mirrors src/model/lafortune.rs (model_and_gradient, model) and src/model/ggx.rs.

const MAX_PARAMS: u32 = 10u;
// Lobes whose value e^(n ln b) is below e^LOBE_CUTOFF (about 1e-13, far under the f32
// resolution of any sum they enter) are 0. Without it sharp lobes make denormal values and
// products, which x86 CPUs (llvmpipe) process many times slower: 2-2.5x on the kernels.
const LOBE_CUTOFF: f32 = -30.0;
// Lobes per BRDF, fixed per pipeline: the branches on it fold away when it is compiled.
override LOBES: u32 = 1u;
// The GGX model instead (with LOBES = 1, so the packed blocks cover its 3 parameters).
override GGX: bool = false;
const INV_PI: f32 = 0.318309886183790671;

struct SampleGeometry {
    cos_i: f32,
    cos_o: f32,
    cos_io: f32,
    // The pixel footprint's normal spread (rad²; SampleGeometry::spread in
    // src/model/geometry.rs).
    spread: f32,
}

// One channel's parameters [rho_d, cxy_1, cz_1, n_1, cxy_2, ...] packed in vectors, and
// a gradient in the same packing: a = p[0..4], b = p[4..8], c = p[8..10] (then zeros).
// On SIMD CPU drivers (llvmpipe) vector components are registers, while a private array
// indexed by a loop variable lives in memory.
struct Params {
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec4<f32>,
}

// Parameter set `index` (BRDF * 3 + channel) of the stage's `params` binding: every stage
// declares `params` as 10 floats per (BRDF, channel).
fn load_params(index: u32) -> Params {
    let o = index * MAX_PARAMS;
    return Params(
        vec4<f32>(params[o], params[o + 1u], params[o + 2u], params[o + 3u]),
        vec4<f32>(params[o + 4u], params[o + 5u], params[o + 6u], params[o + 7u]),
        vec4<f32>(params[o + 8u], params[o + 9u], 0.0, 0.0),
    );
}

// One lobe's value max(0, base)^n and its gradient (d/dcxy, d/dcz, d/dn) times cos_i.
struct Lobe {
    value: f32,
    grad: vec3<f32>,
}

// A lobe averaged over a footprint's normal spread (src/model/lafortune.rs
// blurred_lobe): k exp(n (k ln b + (1 - k) ln rho)), k = 1 / (1 + n s),
// s = 2 spread (1 + cos_i²), 1 - k = n s k.
struct Blurred {
    value: f32,
    k: f32,
    s: f32,
    one_minus_k: f32,
    ln_base: f32,
    ln_rho: f32,
    rho2: f32,
}

fn blurred_lobe(cxy: f32, cz: f32, n: f32, base: f32, ln_base: f32, cos_i: f32, spread: f32) -> Blurred {
    let c2 = cos_i * cos_i;
    let s = 2.0 * spread * (1.0 + c2);
    let k = 1.0 / (1.0 + n * s);
    let one_minus_k = n * s * k;
    let rho2 = max(cxy * cxy * (1.0 - c2) + cz * cz * c2, base * base);
    let ln_rho = 0.5 * log(rho2);
    let exponent = n * (k * ln_base + one_minus_k * ln_rho);
    let value = select(0.0, k * exp(exponent), exponent > LOBE_CUTOFF);
    return Blurred(value, k, s, one_minus_k, ln_base, ln_rho, rho2);
}

fn lobe_and_gradient(cxy: f32, cz: f32, n: f32, tangential: f32, normal: f32, cos_i: f32, spread: f32) -> Lobe {
    let base = cxy * tangential + cz * normal;
    // Branch-free: on SIMD CPU drivers a branch costs both sides plus masked writes.
    // Where base <= 0 the lobe and its gradient (the clamp's subgradient) are 0.
    let positive = base > 0.0;
    let safe_base = select(1.0, base, positive);
    // One logarithm serves the value b^n = exp(n ln b) and its n-derivative.
    let ln_base = log(safe_base);
    if (spread > 0.0) {
        let b = blurred_lobe(cxy, cz, n, safe_base, ln_base, cos_i, spread);
        let v = select(0.0, b.value, positive);
        let c2 = cos_i * cos_i;
        let dlr_x = cxy * (1.0 - c2) / b.rho2;
        let dlr_z = cz * c2 / b.rho2;
        return Lobe(v, cos_i * v * vec3<f32>(
            n * (b.one_minus_k * dlr_x + b.k * tangential / safe_base),
            n * (b.one_minus_k * dlr_z + b.k * normal / safe_base),
            -b.s * b.k + b.k * b.k * b.ln_base + b.one_minus_k * (1.0 + b.k) * b.ln_rho,
        ));
    }
    let exponent = n * ln_base;
    let lobe = select(0.0, exp(exponent), positive && exponent > LOBE_CUTOFF);
    let dlobe_dbase = n * lobe / safe_base;
    return Lobe(lobe, cos_i * vec3<f32>(dlobe_dbase * tangential, dlobe_dbase * normal, lobe * ln_base));
}

fn lobe_value(cxy: f32, cz: f32, n: f32, tangential: f32, normal: f32, cos_i: f32, spread: f32) -> f32 {
    let base = cxy * tangential + cz * normal;
    let positive = base > 0.0;
    let safe_base = select(1.0, base, positive);
    let ln_base = log(safe_base);
    if (spread > 0.0) {
        return select(0.0, blurred_lobe(cxy, cz, n, safe_base, ln_base, cos_i, spread).value, positive);
    }
    let exponent = n * ln_base;
    return select(0.0, exp(exponent), positive && exponent > LOBE_CUTOFF);
}

// f_r cos_i of one channel and its gradient.
struct ModelGradient {
    value: f32,
    grad: Params,
}

// The GGX model's terms of one sample (src/model/ggx.rs `terms`); valid = false below
// either horizon, where f_r is 0.
struct GgxTerms {
    valid: bool,
    f: f32,
    s: f32,
    d: f32,
    vis: f32,
    t: f32,
    n_h: f32,
    inv_len: f32,
    root_i: f32,
    root_o: f32,
}

// The roughness a sample sees through its footprint (src/model/ggx.rs seen_alpha).
fn seen_alpha(alpha: f32, g: SampleGeometry) -> f32 {
    return select(alpha, sqrt(alpha * alpha + 2.0 * g.spread), g.spread > 0.0);
}

// `alpha` is the roughness seen (seen_alpha).
fn ggx_terms(f0: f32, alpha: f32, g: SampleGeometry) -> GgxTerms {
    let v_h2 = 0.5 * (1.0 + g.cos_io);
    let v_h = sqrt(max(v_h2, 0.0));
    let inv_len = select(0.0, 0.5 / v_h, v_h2 > 1e-12);
    let n_h = clamp((g.cos_i + g.cos_o) * inv_len, 0.0, 1.0);
    let s = pow(max(1.0 - v_h, 0.0), 5.0);
    let a2 = alpha * alpha;
    let t = n_h * n_h * (a2 - 1.0) + 1.0;
    let d = a2 * INV_PI / (t * t);
    let root_i = sqrt(a2 + (1.0 - a2) * g.cos_i * g.cos_i);
    let root_o = sqrt(a2 + (1.0 - a2) * g.cos_o * g.cos_o);
    let vis = 1.0 / ((g.cos_i + root_i) * (g.cos_o + root_o));
    let valid = g.cos_i > 0.0 && g.cos_o > 0.0;
    return GgxTerms(valid, f0 + (1.0 - f0) * s, s, d, vis, t, n_h, inv_len, root_i, root_o);
}

// f_r of the GGX model (src/model/ggx.rs ggx_value).
fn ggx_value(p: Params, g: SampleGeometry) -> f32 {
    let t = ggx_terms(p.a.y, seen_alpha(p.a.z, g), g);
    return select(0.0, (1.0 - t.f) * p.a.x * INV_PI + t.f * t.vis * t.d, t.valid);
}

// f_r cos_i of the GGX model and its gradient by (rho_d, f0, alpha) in a.xyz
// (src/model/ggx.rs ggx_model_and_gradient).
fn ggx_model_and_gradient(p: Params, g: SampleGeometry) -> ModelGradient {
    let rho_d = p.a.x;
    // Derivatives by the roughness seen; d seen / d alpha = alpha / seen.
    let alpha = seen_alpha(p.a.z, g);
    let chain = p.a.z / alpha;
    let t = ggx_terms(p.a.y, alpha, g);
    let a2 = alpha * alpha;
    let spec = t.vis * t.d;
    let dd = (t.t - 2.0 * a2 * t.n_h * t.n_h) * INV_PI / (t.t * t.t * t.t);
    let dvis = -t.vis * ((1.0 - g.cos_i * g.cos_i) / (2.0 * t.root_i * (g.cos_i + t.root_i))
        + (1.0 - g.cos_o * g.cos_o) / (2.0 * t.root_o * (g.cos_o + t.root_o)));
    let c = select(0.0, g.cos_i, t.valid);
    let grad = vec4<f32>(
        c * (1.0 - t.f) * INV_PI,
        c * (1.0 - t.s) * (spec - rho_d * INV_PI),
        c * t.f * 2.0 * alpha * (dd * t.vis + t.d * dvis) * chain,
        0.0,
    );
    let value = c * ((1.0 - t.f) * rho_d * INV_PI + t.f * spec);
    return ModelGradient(value, Params(grad, vec4<f32>(0.0), vec4<f32>(0.0)));
}

// [f_r, df/dcos_i, df/dcos_o] of the GGX model with cos_io fixed (src/model/ggx.rs
// ggx_geometry_gradient).
fn ggx_geometry_gradient(p: Params, g: SampleGeometry) -> vec3<f32> {
    let alpha = seen_alpha(p.a.z, g);
    let t = ggx_terms(p.a.y, alpha, g);
    let a2 = alpha * alpha;
    let f = (1.0 - t.f) * p.a.x * INV_PI + t.f * t.vis * t.d;
    let dd_dnh = select(0.0, -4.0 * a2 * t.n_h * (a2 - 1.0) * INV_PI / (t.t * t.t * t.t) * t.inv_len, t.n_h < 1.0);
    let dvis_i = -t.vis * (1.0 + (1.0 - a2) * g.cos_i / t.root_i) / (g.cos_i + t.root_i);
    let dvis_o = -t.vis * (1.0 + (1.0 - a2) * g.cos_o / t.root_o) / (g.cos_o + t.root_o);
    let v = vec3<f32>(f, t.f * (dd_dnh * t.vis + t.d * dvis_i), t.f * (dd_dnh * t.vis + t.d * dvis_o));
    return select(vec3<f32>(0.0), v, t.valid);
}

fn model_and_gradient(p: Params, g: SampleGeometry) -> ModelGradient {
    if (GGX) {
        return ggx_model_and_gradient(p, g);
    }
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let normal = g.cos_i * g.cos_o;
    var f = p.a.x * INV_PI;
    var grad = Params(vec4<f32>(g.cos_i * INV_PI, 0.0, 0.0, 0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    if (LOBES >= 1u) {
        let l1 = lobe_and_gradient(p.a.y, p.a.z, p.a.w, tangential, normal, g.cos_i, g.spread);
        f += l1.value;
        grad.a = vec4<f32>(grad.a.x, l1.grad);
    }
    if (LOBES >= 2u) {
        let l2 = lobe_and_gradient(p.b.x, p.b.y, p.b.z, tangential, normal, g.cos_i, g.spread);
        f += l2.value;
        grad.b = vec4<f32>(l2.grad, 0.0);
    }
    if (LOBES >= 3u) {
        let l3 = lobe_and_gradient(p.b.w, p.c.x, p.c.y, tangential, normal, g.cos_i, g.spread);
        f += l3.value;
        grad.b.w = l3.grad.x;
        grad.c = vec4<f32>(l3.grad.yz, 0.0, 0.0);
    }
    return ModelGradient(f * g.cos_i, grad);
}

// f_r cos_i of one channel.
fn model(p: Params, g: SampleGeometry) -> f32 {
    if (GGX) {
        return g.cos_i * ggx_value(p, g);
    }
    let tangential = g.cos_io - g.cos_i * g.cos_o;
    let normal = g.cos_i * g.cos_o;
    var f = p.a.x * INV_PI;
    if (LOBES >= 1u) {
        f += lobe_value(p.a.y, p.a.z, p.a.w, tangential, normal, g.cos_i, g.spread);
    }
    if (LOBES >= 2u) {
        f += lobe_value(p.b.x, p.b.y, p.b.z, tangential, normal, g.cos_i, g.spread);
    }
    if (LOBES >= 3u) {
        f += lobe_value(p.b.w, p.c.x, p.c.y, tangential, normal, g.cos_i, g.spread);
    }
    return f * g.cos_i;
}

// fetch_sample reads a `Sample` (shaders/shared/sample.wgsl, prepended before this file).
fn fetch_sample(s: u32) -> Sample {
    let x = (s % SAMPLES_PER_ROW) * 2u;
    let y = s / SAMPLES_PER_ROW;
    let geometry = textureLoad(samples, vec2<u32>(x, y), 0);
    let value = textureLoad(samples, vec2<u32>(x + 1u, y), 0);
    return Sample(geometry.x, geometry.y, geometry.z, geometry.w, value.x, value.y, value.z, value.w);
}

// `count` consecutive samples of one lumitexel from `start` in a chunk's texture
// (GpuSegment in src/backend/layout.rs): the work of one texel_errors or projection thread.
struct Segment {
    start: u32,
    count: u32,
}

fn sample_geometry(s: Sample) -> SampleGeometry {
    return SampleGeometry(s.cos_i, s.cos_o, s.cos_io, s.spread);
}

fn sample_value(s: Sample, channel: u32) -> f32 {
    return select(select(s.b, s.g, channel == 1u), s.r, channel == 0u);
}
