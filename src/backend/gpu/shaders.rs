//! The WGSL sources: each stage's file with the shared sample and model prepended (WGSL
//! has no includes), and their validation by naga.

pub const SAMPLE: &str = include_str!("../../../shaders/shared/sample.wgsl");

pub const LAFORTUNE: &str = include_str!("../../../shaders/shared/lafortune.wgsl");

pub const LM_NORMAL_EQUATIONS: &str = include_str!("../../../shaders/lm_normal_equations.wgsl");

pub const TEXEL_ERRORS: &str = include_str!("../../../shaders/texel_errors.wgsl");

pub const PROJECTION: &str = include_str!("../../../shaders/projection.wgsl");

pub const NORMAL_FIT: &str = include_str!("../../../shaders/normal_fit.wgsl");

pub const GATHER_SAMPLES: &str = include_str!("../../../shaders/gather_samples.wgsl");

pub const RELIT: &str = include_str!("../../../shaders/relit.wgsl");

/// Stands alone (no Lafortune model): the silhouette render pass of `register`.
pub const SILHOUETTE: &str = include_str!("../../../shaders/silhouette.wgsl");

/// Every stage as it is compiled: (name, full source).
pub fn stages() -> Vec<(&'static str, String)> {
    [
        ("lm_normal_equations", LM_NORMAL_EQUATIONS),
        ("texel_errors", TEXEL_ERRORS),
        ("projection", PROJECTION),
        ("normal_fit", NORMAL_FIT),
        ("gather_samples", GATHER_SAMPLES),
        ("relit", RELIT),
    ]
    .into_iter()
    .map(|(name, src)| (name, format!("{SAMPLE}\n{LAFORTUNE}\n{src}")))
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

/// The size naga lays out for the global variable `name` of `module`.
#[cfg(test)]
fn global_size(module: &naga::Module, layouter: &naga::proc::Layouter, name: &str) -> usize {
    let (_, global) = module
        .global_variables
        .iter()
        .find(|(_, g)| g.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("no global {name}"));
    layouter[global.ty].size as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shader_validates() {
        for (name, source) in stages()
            .into_iter()
            .chain(crate::backend::gpu::resample_image::stages())
        {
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
            std::mem::size_of::<crate::backend::layout::GpuSample>()
        );
        assert_eq!(
            size_of("Tile") as usize,
            std::mem::size_of::<crate::backend::layout::GpuTile>()
        );
        assert_eq!(
            size_of("Uniforms") as usize,
            std::mem::size_of::<crate::backend::layout::GpuUniforms>()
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
            std::mem::size_of::<crate::backend::layout::GpuSegment>()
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
            std::mem::size_of::<crate::backend::gpu::silhouette::GpuSilhouetteCamera>()
        );
    }

    /// The visibility stage's structs have the sizes naga lays out.
    #[test]
    fn visibility_struct_layouts_match_naga() {
        use crate::backend::gpu::resample_image as v;
        for (name, source) in v::stages() {
            let module = validate(name, &source).unwrap();
            let mut layouter = naga::proc::Layouter::default();
            layouter.update(module.to_ctx()).unwrap();
            let sizes = [
                (
                    "DepthView",
                    std::mem::size_of::<crate::backend::layout::DepthView>(),
                ),
                ("Image", std::mem::size_of::<v::GpuImage>()),
                (
                    "Lens",
                    std::mem::size_of::<crate::backend::layout::GpuLens>(),
                ),
                ("Texel", std::mem::size_of::<v::GpuTexel>()),
                ("SampleExtra", std::mem::size_of::<v::GpuSampleExtra>()),
                ("Uniforms", std::mem::size_of::<v::GpuResampleUniforms>()),
                (
                    "Sample",
                    std::mem::size_of::<crate::backend::layout::GpuSample>(),
                ),
            ];
            let mut checked = 0;
            for (ty, size) in sizes {
                if let Some((handle, _)) = module
                    .types
                    .iter()
                    .find(|(_, t)| t.name.as_deref() == Some(ty))
                {
                    assert_eq!(layouter[handle].size as usize, size, "{name}: {ty}");
                    checked += 1;
                }
            }
            assert!(checked >= 1, "{name}: no shared struct found");
            if name == "resample_image" {
                assert_eq!(
                    checked,
                    sizes.len(),
                    "resample_image declares every shared struct"
                );
                // The uniform array of a batch's images holds MAX_BATCH_IMAGES.
                assert_eq!(
                    global_size(&module, &layouter, "images"),
                    v::MAX_BATCH_IMAGES * std::mem::size_of::<v::GpuImage>()
                );
            }
        }
    }

    /// The normal fit's shared structs have the sizes naga lays out.
    #[test]
    fn normal_fit_layouts_match_naga() {
        let source = &stages()
            .into_iter()
            .find(|(n, _)| *n == "normal_fit")
            .unwrap()
            .1;
        let module = validate("normal_fit", source).unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let size_of = |name: &str| -> usize {
            let (handle, _) = module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no struct {name}"));
            layouter[handle].size as usize
        };
        use crate::backend::normal_problems::{NormalResult, NormalSample, NormalTexel};
        assert_eq!(size_of("NormalTexel"), std::mem::size_of::<NormalTexel>());
        assert_eq!(size_of("NormalResult"), std::mem::size_of::<NormalResult>());
        assert_eq!(
            size_of("Uniforms"),
            std::mem::size_of::<crate::backend::gpu::normal_fit::NormalFitUniforms>()
        );
        // The basis uniform array holds NORMAL_FIT_MAX_BASIS BRDFs × 3 channels × 3 vectors.
        assert_eq!(
            global_size(&module, &layouter, "basis_params"),
            crate::backend::gpu::normal_fit::NORMAL_FIT_MAX_BASIS * 3 * 12 * 4
        );
        // Samples share the other kernels' two-texel layout.
        assert_eq!(
            std::mem::size_of::<NormalSample>(),
            std::mem::size_of::<crate::backend::layout::GpuSample>()
        );
    }
}

#[cfg(test)]
mod gather_tests {
    use super::*;

    /// The member gather's structs have the sizes naga lays out.
    #[test]
    fn gather_layouts_match_naga() {
        let source = &stages()
            .into_iter()
            .find(|(n, _)| *n == "gather_samples")
            .unwrap()
            .1;
        let module = validate("gather_samples", source).unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        for (name, size) in [
            (
                "GatherSegment",
                std::mem::size_of::<crate::backend::layout::GatherSegment>(),
            ),
            (
                "GatherUniforms",
                std::mem::size_of::<crate::backend::layout::GpuUniforms>(),
            ),
        ] {
            let (handle, _) = module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no struct {name}"));
            assert_eq!(layouter[handle].size as usize, size, "{name}");
        }
    }
}
