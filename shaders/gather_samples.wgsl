// gather_samples: a member upload of lm_normal_equations built on the device from the
// samples already there (the data set's chunk textures), so that a GPU fit never sends
// samples back up. The CPU reference is `gather_samples` in src/backend/cpu/gather_samples.rs, which builds
// the same run from the lumitexels. gather_normal_samples makes the normal fit's samples
// the same way: the directions in the texel's frame, as `NormalProblems::build` (its CPU
// reference, NormalProblems::build in src/backend/normal_problems.rs) makes them.
//
// One thread per GATHER_RUN consecutive samples to copy. The copies are GatherSegments (a
// lumitexel's samples, or the part of them in this source chunk and output piece), sorted
// by `work`, the running total of their lengths: a thread finds the segment of its first
// sample by binary search and walks on from there (storage loads with per-thread indexes
// are scalar loops on llvmpipe: one search per sample made the gather slower than
// building the runs on the host). Padding between runs is never written, so it stays the
// zero sample the buffer was cleared to.

struct GatherUniforms {
    // Segments in this dispatch, and the first work item of this dispatch.
    segments: u32,
    first_work: u32,
    // Work items in this dispatch.
    work: u32,
    pad: u32,
}

struct GatherSegment {
    // Work items before this segment, over the dispatch's segments.
    work: u32,
    // First sample in the source chunk, and its place in the output piece.
    source: u32,
    destination: u32,
    count: u32,
    // gather_normal_samples: the index of the segment's texel frame.
    frame: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> u: GatherUniforms;
@group(0) @binding(1) var samples: texture_2d<f32>;
// Declared for the shared model code (every stage has it); this entry point does not read it.
@group(0) @binding(2) var<storage, read> params: array<f32>;
@group(0) @binding(3) var<storage, read> segments: array<GatherSegment>;
@group(0) @binding(4) var<storage, read_write> gathered: array<vec4<f32>>;
// gather_normal_samples only: per frame the tangent, bitangent and mesh normal (xyz), and
// the samples' directions (w_i and the image, w_o) in the samples' layout.
@group(0) @binding(5) var<storage, read> frames: array<vec4<f32>>;
@group(0) @binding(6) var extras: texture_2d<f32>;

// The segment of work item `work`, found by binary search.
fn find_segment(work: u32) -> u32 {
    var lo = 0u;
    var hi = u.segments;
    while hi - lo > 1u {
        let mid = (lo + hi) / 2u;
        if segments[mid].work <= work {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

const GATHER_RUN: u32 = 16u;

// Walk on from segment `lo` to the one that holds work item `work` (later or the same).
fn walk_to(work: u32, lo: ptr<function, u32>, segment: ptr<function, GatherSegment>) {
    while work - (*segment).work >= (*segment).count {
        *lo += 1u;
        *segment = segments[*lo];
    }
}

@compute @workgroup_size(64)
fn gather_samples(@builtin(global_invocation_id) id: vec3<u32>) {
    let first = (id.x + id.y * 65535u * 64u) * GATHER_RUN;
    if first >= u.work {
        return;
    }
    var lo = find_segment(u.first_work + first);
    var segment = segments[lo];
    for (var k = 0u; k < min(GATHER_RUN, u.work - first); k++) {
        let work = u.first_work + first + k;
        walk_to(work, &lo, &segment);
        let offset = work - segment.work;
        let s = segment.source + offset;
        let x = (s % SAMPLES_PER_ROW) * 2u;
        let y = s / SAMPLES_PER_ROW;
        let destination = segment.destination + offset;
        gathered[2u * destination] = textureLoad(samples, vec2<u32>(x, y), 0);
        gathered[2u * destination + 1u] = textureLoad(samples, vec2<u32>(x + 1u, y), 0);
    }
}

@compute @workgroup_size(64)
fn gather_normal_samples(@builtin(global_invocation_id) id: vec3<u32>) {
    let first = (id.x + id.y * 65535u * 64u) * GATHER_RUN;
    if first >= u.work {
        return;
    }
    var lo = find_segment(u.first_work + first);
    var segment = segments[lo];
    for (var k = 0u; k < min(GATHER_RUN, u.work - first); k++) {
        let work = u.first_work + first + k;
        walk_to(work, &lo, &segment);
        let offset = work - segment.work;
        let s = segment.source + offset;
        let x = (s % SAMPLES_PER_ROW) * 2u;
        let y = s / SAMPLES_PER_ROW;
        let value = textureLoad(samples, vec2<u32>(x + 1u, y), 0);
        let w_i = textureLoad(extras, vec2<u32>(x, y), 0).xyz;
        let w_o = textureLoad(extras, vec2<u32>(x + 1u, y), 0).xyz;
        let tangent = frames[3u * segment.frame].xyz;
        let bitangent = frames[3u * segment.frame + 1u].xyz;
        let destination = segment.destination + offset;
        // NormalSample: the tangent-plane parts of w_i and w_o in the frame (their z
        // follow), the value and the footprint's spread.
        gathered[2u * destination] = vec4<f32>(dot(w_i, tangent), dot(w_i, bitangent), dot(w_o, tangent), dot(w_o, bitangent));
        gathered[2u * destination + 1u] = value;
    }
}
