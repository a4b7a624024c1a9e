// depth: the mesh's depth from one view (a camera at its image's resolution, or a light's
// shadow map), depth only. The rasteriser adds the slope-scaled depth bias of shadow maps
// (set on the pipeline, see src/backend/gpu/resample_image.rs). The CPU reference is
// src/backend/cpu/depth.rs (a ray cast through each pixel centre); what the maps decide
// is the ray casting of src/model/visibility.rs.

@group(0) @binding(0) var<uniform> view: DepthView;

@vertex
fn depth(@location(0) position: vec3<f32>) -> @builtin(position) vec4<f32> {
    return clip_of_view(view, to_view(view, position));
}
