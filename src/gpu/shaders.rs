//! The WGSL sources: each stage's file with the shared model prepended (WGSL has no
//! includes), and their validation by naga.

pub const LAFORTUNE: &str = include_str!("../../shaders/lafortune.wgsl");
pub const LM_NORMAL_EQUATIONS: &str = include_str!("../../shaders/lm_normal_equations.wgsl");
pub const TEXEL_ERRORS: &str = include_str!("../../shaders/texel_errors.wgsl");
pub const PROJECTION: &str = include_str!("../../shaders/projection.wgsl");
/// Stands alone (no Lafortune model): the silhouette render pass of `register`.
pub const SILHOUETTE: &str = include_str!("../../shaders/silhouette.wgsl");

/// Every stage as it is compiled: (name, full source).
pub fn stages() -> Vec<(&'static str, String)> {
    [
        ("lm_normal_equations", LM_NORMAL_EQUATIONS),
        ("texel_errors", TEXEL_ERRORS),
        ("projection", PROJECTION),
    ]
    .into_iter()
    .map(|(name, src)| (name, format!("{LAFORTUNE}\n{src}")))
    .chain(std::iter::once(("silhouette", SILHOUETTE.to_string())))
    .collect()
}

/// Parse and validate a WGSL source with naga; the error says where.
pub fn validate(name: &str, source: &str) -> Result<naga::Module, String> {
    let module = naga::front::wgsl::parse_str(source)
        .map_err(|e| format!("{name}: {}", e.emit_to_string(source)))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .map_err(|e| format!("{name}: {}", e.emit_to_string(source)))?;
    Ok(module)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shader_validates() {
        for (name, source) in stages() {
            validate(name, &source).unwrap_or_else(|e| panic!("{e}"));
        }
    }

    /// The structs shared with WGSL have the sizes naga lays out.
    #[test]
    fn struct_layouts_match_naga() {
        let (_, source) = &stages()[0];
        let module = validate("lm_normal_equations", source).unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let size_of = |name: &str| -> u32 {
            let (handle, _) = module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no struct {name}"));
            layouter[handle].size
        };
        assert_eq!(
            size_of("Sample") as usize,
            std::mem::size_of::<crate::gpu::GpuSample>()
        );
        assert_eq!(
            size_of("Tile") as usize,
            std::mem::size_of::<crate::gpu::GpuTile>()
        );
        assert_eq!(
            size_of("Uniforms") as usize,
            std::mem::size_of::<crate::gpu::GpuUniforms>()
        );
        let (_, source) = &stages()[1];
        let module = validate("texel_errors", source).unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let (handle, _) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Segment"))
            .unwrap();
        assert_eq!(
            layouter[handle].size as usize,
            std::mem::size_of::<crate::gpu::GpuSegment>()
        );
        let module = validate("silhouette", SILHOUETTE).unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let (handle, _) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("SilhouetteCamera"))
            .unwrap();
        assert_eq!(
            layouter[handle].size as usize,
            std::mem::size_of::<crate::gpu::silhouette::GpuSilhouetteCamera>()
        );
    }
}
