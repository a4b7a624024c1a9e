// gather_samples: a member upload of lm_normal_equations built on the device from the
// samples already there (the data set's chunk textures), so that a GPU fit never sends
// samples back up. The CPU reference is `gather_samples` in src/gpu/mod.rs, which builds
// the same run from the lumitexels.
//
// One thread per sample to copy. The copies are GatherSegments (a lumitexel's samples,
// or the part of them in this source chunk and output piece), sorted by `work`, the
// running total of their lengths: a thread finds its segment by binary search. Padding
// between runs is never written, so it stays the zero sample the buffer was cleared to.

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
}

@group(0) @binding(0) var<uniform> u: GatherUniforms;
@group(0) @binding(1) var samples: texture_2d<f32>;
// Declared for the shared model code (every stage has it); this entry point does not read it.
@group(0) @binding(2) var<storage, read> params: array<f32>;
@group(0) @binding(3) var<storage, read> segments: array<GatherSegment>;
@group(0) @binding(4) var<storage, read_write> gathered: array<vec4<f32>>;

@compute @workgroup_size(64)
fn gather_samples(@builtin(global_invocation_id) id: vec3<u32>) {
    let w = id.x + id.y * 65535u * 64u;
    if w >= u.work {
        return;
    }
    let work = u.first_work + w;
    // The last segment whose first work item is at or before `work`.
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
    let segment = segments[lo];
    let offset = work - segment.work;
    if offset >= segment.count {
        return;
    }
    let s = segment.source + offset;
    let x = (s % SAMPLES_PER_ROW) * 2u;
    let y = s / SAMPLES_PER_ROW;
    let destination = segment.destination + offset;
    gathered[2u * destination] = textureLoad(samples, vec2<u32>(x, y), 0);
    gathered[2u * destination + 1u] = textureLoad(samples, vec2<u32>(x + 1u, y), 0);
}
