// normal_fit: per-texel normal refinement, one texel per thread (Gpufit's layout of many
// small fits): Levenberg-Marquardt over the tilt (a, b) of the normal normalize(a, b, 1)
// in the texel's mesh frame, with its projected BRDF fixed. Mirrors src/backend/cpu/normal_fit.rs
// (normal_fit_texel, texel_sums, normal_model, brdf_and_geometry_gradient, texel_cost,
// normal_value, brdf_value) line by line.
//
// llvmpipe ends any loop after 65535 iterations per invocation: the host sends a texel
// here only if (max_iterations + 2 + 8 * search_rings) * samples * basis stays well
// below that.

const STOP_GRADIENT: u32 = 0u;
const STOP_STEP: u32 = 1u;
const STOP_COST_CHANGE: u32 = 2u;
const STOP_COST_ZERO: u32 = 3u;
const STOP_PREDICTED: u32 = 4u;
const STOP_TRUST_REGION: u32 = 5u;
const STOP_MAX_ITERATIONS: u32 = 6u;
const STOP_NO_DATA: u32 = 7u;

// NormalFitUniforms in src/backend/gpu/normal_fit.rs: the LM options as f32.
struct Uniforms {
    basis: u32,
    texels: u32,
    max_iterations: u32,
    pad: u32,
    gradient_tolerance: f32,
    parameter_tolerance: f32,
    function_tolerance: f32,
    initial_trust_region_radius: f32,
    min_trust_region_radius: f32,
    max_trust_region_radius: f32,
    min_diagonal: f32,
    max_diagonal: f32,
    min_relative_decrease: f32,
    cost_precision: f32,
    max_tilt: f32,
    // The coarse search: ring r lies at tan(r * search_step) around the start.
    search_step: f32,
    search_rings: u32,
    pad3: u32,
    pad4: u32,
    pad5: u32,
}

struct NormalTexel {
    start: u32,
    count: u32,
    start_a: f32,
    start_b: f32,
    prior: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

struct NormalResult {
    a: f32,
    b: f32,
    initial_cost: f32,
    final_cost: f32,
    iterations: u32,
    accepted_steps: u32,
    stop: u32,
    non_finite_steps: u32,
}

@group(0) @binding(0) var<uniform> u: Uniforms;
// Per sample two texels: (w_i.x, w_i.y, w_o.x, w_o.y) in the mesh frame, (r, g, b, spread).
@group(0) @binding(1) var samples: texture_2d<f32>;
// The basis BRDFs, three vectors per (BRDF, channel) in Params' packing, in a uniform
// buffer: llvmpipe loads a uniform buffer at a thread-independent index once per SIMD
// vector, a storage buffer inside a branch once per lane (1.5x the whole kernel).
// MAX_BASIS is NORMAL_FIT_MAX_BASIS in src/backend/gpu/normal_fit.rs.
const MAX_BASIS: u32 = 16u;
@group(0) @binding(2) var<uniform> basis_params: array<vec4<f32>, 144>;
@group(0) @binding(3) var<storage, read> texels: array<NormalTexel>;
@group(0) @binding(4) var<storage, read> texel_weights: array<f32>;
@group(0) @binding(5) var<storage, read_write> results: array<NormalResult>;
// lafortune.wgsl's load_params reads `params`; this stage reads load_basis instead and
// binds nothing here.
@group(0) @binding(6) var<storage, read> params: array<f32>;

fn load_basis(index: u32) -> Params {
    return Params(basis_params[index * 3u], basis_params[index * 3u + 1u], basis_params[index * 3u + 2u]);
}

// The texel's blend weights, read once per thread (not per sample and BRDF).
alias Weights = array<f32, MAX_BASIS>;

struct NormalSample {
    wi: vec3<f32>,
    wo: vec3<f32>,
    r: vec3<f32>,
    spread: f32,
}

fn fetch_normal_sample(s: u32) -> NormalSample {
    let x = (s % SAMPLES_PER_ROW) * 2u;
    let y = s / SAMPLES_PER_ROW;
    let a = textureLoad(samples, vec2<u32>(x, y), 0);
    let b = textureLoad(samples, vec2<u32>(x + 1u, y), 0);
    // w_i.z = cos_i and w_o.z = cos_o on the mesh normal are positive (see NormalSample in
    // src/backend/normal_problems.rs): unit_z.
    let wi_z = sqrt(max(0.0, 1.0 - a.x * a.x - a.y * a.y));
    let wo_z = sqrt(max(0.0, 1.0 - a.z * a.z - a.w * a.w));
    return NormalSample(vec3<f32>(a.xy, wi_z), vec3<f32>(a.zw, wo_z), b.xyz, b.w);
}

// One lobe's value and its derivatives by cos_i and cos_o (through the footprint's
// spread: lafortune.wgsl's blurred_lobe, src/model/lafortune.rs
// BlurredLobe::geometry_gradient).
fn lobe_geometry(cxy: f32, cz: f32, n: f32, cos_i: f32, cos_o: f32, cos_io: f32, spread: f32) -> vec3<f32> {
    let base = cxy * (cos_io - cos_i * cos_o) + cz * cos_i * cos_o;
    let positive = base > 0.0;
    let safe_base = select(1.0, base, positive);
    if (spread > 0.0) {
        let b = blurred_lobe(cxy, cz, n, safe_base, log(safe_base), cos_i, spread);
        let v = select(0.0, b.value, positive);
        let db_dci = (cz - cxy) * cos_o;
        let db_dco = (cz - cxy) * cos_i;
        let dlr_dci = (cz * cz - cxy * cxy) * cos_i / b.rho2;
        let dk_dci = -n * b.k * b.k * 4.0 * spread * cos_i;
        let dln_dci = dk_dci / b.k + n * b.one_minus_k * dlr_dci + n * dk_dci * (b.ln_base - b.ln_rho)
            + n * b.k * db_dci / safe_base;
        return vec3<f32>(v, v * dln_dci, v * n * b.k * db_dco / safe_base);
    }
    let lobe = select(0.0, exp(n * log(safe_base)), positive);
    let dlobe_dbase = n * lobe / safe_base;
    return vec3<f32>(lobe, dlobe_dbase * (cz - cxy) * cos_o, dlobe_dbase * (cz - cxy) * cos_i);
}

// [f, df/dcos_i, df/dcos_o] of one channel.
fn brdf_and_geometry_gradient(p: Params, cos_i: f32, cos_o: f32, cos_io: f32, spread: f32) -> vec3<f32> {
    if (GGX) {
        return ggx_geometry_gradient(p, SampleGeometry(cos_i, cos_o, cos_io, spread));
    }
    var v = vec3<f32>(p.a.x * INV_PI, 0.0, 0.0);
    if (LOBES >= 1u) {
        v += lobe_geometry(p.a.y, p.a.z, p.a.w, cos_i, cos_o, cos_io, spread);
    }
    if (LOBES >= 2u) {
        v += lobe_geometry(p.b.x, p.b.y, p.b.z, cos_i, cos_o, cos_io, spread);
    }
    if (LOBES >= 3u) {
        v += lobe_geometry(p.b.w, p.c.x, p.c.y, cos_i, cos_o, cos_io, spread);
    }
    return v;
}

// f of one channel: the value of brdf_and_geometry_gradient (the search needs no
// derivatives), from lafortune.wgsl's lobe_value.
fn brdf_value(p: Params, cos_i: f32, cos_o: f32, cos_io: f32, spread: f32) -> f32 {
    if (GGX) {
        return ggx_value(p, SampleGeometry(cos_i, cos_o, cos_io, spread));
    }
    let tangential = cos_io - cos_i * cos_o;
    let normal = cos_i * cos_o;
    var f = p.a.x * INV_PI;
    if (LOBES >= 1u) {
        f += lobe_value(p.a.y, p.a.z, p.a.w, tangential, normal, cos_i, spread);
    }
    if (LOBES >= 2u) {
        f += lobe_value(p.b.x, p.b.y, p.b.z, tangential, normal, cos_i, spread);
    }
    if (LOBES >= 3u) {
        f += lobe_value(p.b.w, p.c.x, p.c.y, tangential, normal, cos_i, spread);
    }
    return f;
}

struct TexelSums {
    cost: f32,
    g: vec2<f32>,
    // h_aa, h_ab, h_bb
    h: vec3<f32>,
}

fn texel_sums(x: vec2<f32>, texel: NormalTexel, weights: ptr<function, Weights>) -> TexelSums {
    let w = 1.0 / f32(max(texel.count, 1u));
    let lambda = texel.prior;
    var cost = lambda * dot(x, x);
    var g = lambda * x;
    var h = vec3<f32>(lambda, 0.0, lambda);
    let len = sqrt(dot(x, x) + 1.0);
    let n = vec3<f32>(x, 1.0) / len;
    for (var s = texel.start; s < texel.start + texel.count; s++) {
        let smp = fetch_normal_sample(s);
        let cos_i = dot(n, smp.wi);
        let cos_o = dot(n, smp.wo);
        let cos_io = dot(smp.wi, smp.wo);
        var value = vec3<f32>(0.0);
        var ja = vec3<f32>(0.0);
        var jb = vec3<f32>(0.0);
        if (cos_i > 0.0 && cos_o > 0.0) {
            // d cos / d a = (w.x - cos n.x) / len.
            let dci = (smp.wi.xy - cos_i * n.xy) / len;
            let dco = (smp.wo.xy - cos_o * n.xy) / len;
            var f = vec3<f32>(0.0);
            var df_dci = vec3<f32>(0.0);
            var df_dco = vec3<f32>(0.0);
            for (var m = 0u; m < u.basis; m++) {
                let wm = (*weights)[m];
                if (wm != 0.0) {
                    let vr = brdf_and_geometry_gradient(load_basis(m * 3u), cos_i, cos_o, cos_io, smp.spread);
                    let vg = brdf_and_geometry_gradient(load_basis(m * 3u + 1u), cos_i, cos_o, cos_io, smp.spread);
                    let vb = brdf_and_geometry_gradient(load_basis(m * 3u + 2u), cos_i, cos_o, cos_io, smp.spread);
                    f += wm * vec3<f32>(vr.x, vg.x, vb.x);
                    df_dci += wm * vec3<f32>(vr.y, vg.y, vb.y);
                    df_dco += wm * vec3<f32>(vr.z, vg.z, vb.z);
                }
            }
            let dm_dci = f + cos_i * df_dci;
            let dm_dco = cos_i * df_dco;
            value = f * cos_i;
            ja = dm_dci * dci.x + dm_dco * dco.x;
            jb = dm_dci * dci.y + dm_dco * dco.y;
        }
        let e = value - smp.r;
        cost += w * dot(e, e);
        g += w * vec2<f32>(dot(ja, e), dot(jb, e));
        h += w * vec3<f32>(dot(ja, ja), dot(ja, jb), dot(jb, jb));
    }
    return TexelSums(cost, g, h);
}

// The cost of texel_sums alone, for the coarse search.
fn texel_cost(x: vec2<f32>, texel: NormalTexel, weights: ptr<function, Weights>) -> f32 {
    let w = 1.0 / f32(max(texel.count, 1u));
    var cost = texel.prior * dot(x, x);
    let len = sqrt(dot(x, x) + 1.0);
    let n = vec3<f32>(x, 1.0) / len;
    for (var s = texel.start; s < texel.start + texel.count; s++) {
        let smp = fetch_normal_sample(s);
        let cos_i = dot(n, smp.wi);
        let cos_o = dot(n, smp.wo);
        let cos_io = dot(smp.wi, smp.wo);
        var value = vec3<f32>(0.0);
        if (cos_i > 0.0 && cos_o > 0.0) {
            var f = vec3<f32>(0.0);
            for (var m = 0u; m < u.basis; m++) {
                let wm = (*weights)[m];
                if (wm != 0.0) {
                    let vr = brdf_value(load_basis(m * 3u), cos_i, cos_o, cos_io, smp.spread);
                    let vg = brdf_value(load_basis(m * 3u + 1u), cos_i, cos_o, cos_io, smp.spread);
                    let vb = brdf_value(load_basis(m * 3u + 2u), cos_i, cos_o, cos_io, smp.spread);
                    f += wm * vec3<f32>(vr, vg, vb);
                }
            }
            value = f * cos_i;
        }
        let e = value - smp.r;
        cost += w * dot(e, e);
    }
    return cost;
}

fn clamp_tilt(x: vec2<f32>) -> vec2<f32> {
    let len = length(x);
    return select(x, x * (u.max_tilt / len), len > u.max_tilt);
}

@compute @workgroup_size(64)
fn normal_fit(@builtin(global_invocation_id) gid: vec3<u32>) {
    let entry = gid.x + gid.y * 65535u * 64u;
    if (entry >= u.texels) {
        return;
    }
    let texel = texels[entry];
    var weights: Weights;
    for (var m = 0u; m < u.basis; m++) {
        weights[m] = texel_weights[entry * u.basis + m];
    }
    var x = clamp_tilt(vec2<f32>(texel.start_a, texel.start_b));
    var current = texel_sums(x, texel, &weights);
    let initial_cost = current.cost;
    // Coarse search: rings of 8 tilts around the start (odd rings turned by half a step),
    // on costs alone; the sums of the best are made once after it.
    let start = x;
    var best = current.cost;
    for (var ring = 1u; ring <= u.search_rings; ring++) {
        let radius = tan(f32(ring) * u.search_step);
        for (var d = 0u; d < 8u; d++) {
            let angle = 0.785398163397448310 * (f32(d) + 0.5 * f32(ring % 2u));
            let cand = clamp_tilt(start + radius * vec2<f32>(cos(angle), sin(angle)));
            let cost = texel_cost(cand, texel, &weights);
            if (cost < best) {
                x = cand;
                best = cost;
            }
        }
    }
    if (best < current.cost) {
        current = texel_sums(x, texel, &weights);
    }
    var result = NormalResult(x.x, x.y, initial_cost, current.cost, 0u, 0u, STOP_MAX_ITERATIONS, 0u);
    if (texel.count == 0u) {
        result.stop = STOP_NO_DATA;
        results[entry] = result;
        return;
    }
    if (current.cost == 0.0) {
        result.stop = STOP_COST_ZERO;
        results[entry] = result;
        return;
    }
    var radius = u.initial_trust_region_radius;
    var decrease_factor = 2.0;
    for (var iteration = 0u; iteration < u.max_iterations; iteration++) {
        let g = current.g;
        let h = current.h;
        // On the tilt bound, descent outward is blocked.
        var pg = g;
        let len = length(x);
        if (len >= u.max_tilt * (1.0 - 1e-6)) {
            let outward = dot(g, x) / len;
            if (outward < 0.0) {
                pg = g - outward * x / len;
            }
        }
        if (2.0 * max(abs(pg.x), abs(pg.y)) <= u.gradient_tolerance) {
            result.stop = STOP_GRADIENT;
            break;
        }
        let d0 = clamp(h.x, u.min_diagonal, u.max_diagonal);
        let d1 = clamp(h.z, u.min_diagonal, u.max_diagonal);
        let a00 = h.x + d0 / radius;
        let a11 = h.z + d1 / radius;
        let a01 = h.y;
        let det = a00 * a11 - a01 * a01;
        let step = vec2<f32>(-(a11 * g.x - a01 * g.y) / det, -(a00 * g.y - a01 * g.x) / det);
        let cand = clamp_tilt(x + step);
        // x - x != 0 catches NaN and infinities without isinf/isnan (WGSL has neither).
        let finite = all(cand - cand == vec2<f32>(0.0));
        result.iterations += 1u;
        if (!(det > 0.0) || !finite) {
            result.non_finite_steps += 1u;
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            if (radius < u.min_trust_region_radius) {
                result.stop = STOP_TRUST_REGION;
                break;
            }
            continue;
        }
        let delta = cand - x;
        if (length(delta) <= u.parameter_tolerance * (len + u.parameter_tolerance)) {
            result.stop = STOP_STEP;
            break;
        }
        let lin = dot(delta, g);
        let quad = delta.x * (h.x * delta.x + h.y * delta.y) + delta.y * (h.y * delta.x + h.z * delta.y);
        let predicted = -(2.0 * lin + quad);
        if (predicted <= u.cost_precision * current.cost) {
            result.stop = STOP_PREDICTED;
            break;
        }
        let next = texel_sums(cand, texel, &weights);
        let actual = current.cost - next.cost;
        let rho = actual / predicted;
        let next_finite = next.cost - next.cost == 0.0;
        if (next_finite && actual > 0.0 && rho > u.min_relative_decrease) {
            let old = current.cost;
            x = cand;
            current = next;
            result.accepted_steps += 1u;
            let r = 2.0 * rho - 1.0;
            let factor = max(1.0 - r * r * r, 1.0 / 3.0);
            radius = min(radius / factor, u.max_trust_region_radius);
            decrease_factor = 2.0;
            if (actual < u.function_tolerance * old) {
                result.stop = STOP_COST_CHANGE;
                break;
            }
        } else {
            if (!next_finite) {
                result.non_finite_steps += 1u;
            }
            radius /= decrease_factor;
            decrease_factor *= 2.0;
            if (radius < u.min_trust_region_radius) {
                result.stop = STOP_TRUST_REGION;
                break;
            }
        }
    }
    result.a = x.x;
    result.b = x.y;
    result.final_cost = current.cost;
    results[entry] = result;
}
