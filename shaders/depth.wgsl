// depth: the mesh's depth from one view (a camera at its image's resolution, or a light's
// shadow map), depth only. The rasteriser adds the slope-scaled depth bias (set on the
// pipeline, see src/gpu/visibility.rs). The CPU reference of what these maps decide is
// the ray casting of src/visibility.rs.

@group(0) @binding(0) var<uniform> view: DepthView;

@vertex
fn depth(@location(0) position: vec3<f32>) -> @builtin(position) vec4<f32> {
    return clip_of_view(view, to_view(view, position));
}
