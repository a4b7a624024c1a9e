//! Flag groups several commands share, and their conversion into the library's options.

use anyhow::Result;
use clap::Args;

use crate::cli::device::{BackendChoice, VisibilityChoice};
use crate::fit::validate::ValidationOptions;
use crate::fit::FitOptions;
use crate::io::scan::ScanLoadOptions;
use crate::lab::synth::scenes::SceneKind;
use crate::lab::synth::SynthOptions;
use crate::model::lafortune::BasisModel;
use crate::model::mesh::MeshLoadOptions;
use crate::model::visibility::VisibilityOptions;
use crate::stages::cluster::ClusterOptions;
use crate::stages::resample::ResampleOptions;

#[derive(Args)]
pub struct FitArgs {
    /// Number of basis BRDFs; by default chosen by the projected-error criterion.
    #[arg(long)]
    pub clusters: Option<usize>,
    /// Lobes per basis BRDF (1-3); by default chosen by validation (1 without it).
    #[arg(long)]
    pub lobes: Option<usize>,
    /// The basis BRDFs' form: lafortune (lobes, SPEC section 2), ggx (one GGX lobe with
    /// Fresnel over a diffuse term, glTF's model), or auto: chosen by validation among
    /// both (Lafortune without validation).
    #[arg(long, value_enum, default_value = "auto")]
    pub model: ModelChoice,
    /// Each basis BRDF's lobe shapes (Lafortune: exponent and direction of each lobe;
    /// GGX: roughness) per colour channel, or shared by the three channels with only
    /// magnitudes and diffuse colour per channel; auto: chosen by validation (per channel
    /// without it).
    #[arg(long, value_enum, default_value = "auto")]
    pub lobe_shapes: LobeShapes,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendChoice,
    /// Keep the mesh normals: skip the per-texel normal fit.
    #[arg(long)]
    pub no_normal_fit: bool,
    /// Relief passes after the first fit: integrate the fitted normals to heights
    /// (`height.exr`), resample against the displaced surface, fit again; 0 fits on the
    /// mesh only (0-4).
    #[arg(long, default_value_t = FitOptions::default().relief.passes)]
    pub relief_passes: usize,
    /// Share of the photographs (whole cameras) held out to choose the model by how well
    /// it re-renders them, and to report that error; 0 turns validation off.
    #[arg(long, default_value_t = 0.1)]
    pub validate: f64,
    /// The final projection's sparsity prior (an L1 penalty on every weight but the
    /// nearest cluster's, relative to the texel's mean squared sample; 0 to 1); by default
    /// validation tries 0 and 0.1 (0 without validation).
    #[arg(long)]
    pub projection_sparsity: Option<f64>,
}

impl FitArgs {
    pub fn options(&self, visibility: &VisibilityArgs) -> Result<FitOptions> {
        let mut options = fit_options(
            self.clusters,
            self.lobes.unwrap_or(1),
            !self.no_normal_fit,
            visibility,
        )?;
        options.relief.passes = self.relief_passes;
        if self.model == ModelChoice::Ggx {
            options.cluster.model = BasisModel::Ggx;
        }
        options.cluster.shared_shape = self.lobe_shapes == LobeShapes::Shared;
        if let Some(s) = self.projection_sparsity {
            if !(0.0..=1.0).contains(&s) {
                anyhow::bail!("--projection-sparsity is {s}; it must be from 0 to 1");
            }
            options.projection_sparsity = s;
        }
        options.validate().map_err(anyhow::Error::msg)?;
        Ok(options)
    }

    /// Validation options: `--validate`, with the lobe counts to try (`--lobes` fixes it).
    pub fn validation(&self) -> Result<ValidationOptions> {
        if !(0.0..=0.5).contains(&self.validate) {
            anyhow::bail!("--validate must be a fraction from 0 (off) to 0.5");
        }
        let defaults = ValidationOptions::default();
        Ok(ValidationOptions {
            fraction: self.validate,
            lobes: self.lobes.map_or(defaults.lobes, |l| (l, l)),
            lafortune: self.model != ModelChoice::Ggx,
            ggx: self.model != ModelChoice::Lafortune,
            try_sparsity: self.projection_sparsity.is_none(),
            try_shared_shape: self.lobe_shapes == LobeShapes::Auto,
            try_cluster_counts: self.clusters.is_none(),
            ..defaults
        })
    }
}

/// The fit's options from the flags `fit` and `compare` share.
pub fn fit_options(
    clusters: Option<usize>,
    lobes: usize,
    normal_fit: bool,
    visibility: &VisibilityArgs,
) -> Result<FitOptions> {
    let options = FitOptions {
        cluster: ClusterOptions {
            lobes,
            clusters,
            ..ClusterOptions::default()
        },
        resample: visibility.options(),
        normal_fit,
        ..FitOptions::default()
    };
    options.validate().map_err(anyhow::Error::msg)?;
    Ok(options)
}

#[derive(Args)]
pub struct LoadArgs {
    /// Drop degenerate triangles (zero area in 3D or UV) instead of failing; they are counted.
    #[arg(long)]
    pub skip_degenerate: bool,
    /// Read files that scan.json names by absolute paths, `..` or symbolic links (by
    /// default only plain files inside the scan folder are read).
    #[arg(long)]
    pub allow_outside_paths: bool,
}

impl LoadArgs {
    pub fn options(&self) -> ScanLoadOptions {
        ScanLoadOptions {
            mesh: MeshLoadOptions {
                skip_degenerate: self.skip_degenerate,
            },
            paths: crate::io::paths::PathPolicy {
                allow_outside: self.allow_outside_paths,
            },
        }
    }
}

#[derive(Args)]
pub struct VisibilityArgs {
    /// Minimum cosine between normal and view direction for a sample.
    #[arg(long, default_value_t = VisibilityOptions::default().min_cos_view)]
    pub min_cos_view: f32,
    /// Minimum cosine between normal and light direction for a sample.
    #[arg(long, default_value_t = VisibilityOptions::default().min_cos_light)]
    pub min_cos_light: f32,
    /// Where visibility and resampling run: cpu (ray casting, the reference) or gpu (depth
    /// and shadow maps); default: the fit's backend.
    #[arg(long, value_enum)]
    pub visibility: Option<VisibilityChoice>,
}

impl VisibilityArgs {
    pub fn options(&self) -> ResampleOptions {
        ResampleOptions {
            visibility: VisibilityOptions {
                min_cos_view: self.min_cos_view,
                min_cos_light: self.min_cos_light,
                ..VisibilityOptions::default()
            },
        }
    }
}

/// `fit --model`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelChoice {
    Auto,
    Lafortune,
    Ggx,
}

/// `fit --lobe-shapes`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LobeShapes {
    Auto,
    PerChannel,
    Shared,
}

/// `fit-samples --model` (one fit, nothing to choose by).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplesModel {
    Lafortune,
    Ggx,
}

impl SamplesModel {
    pub fn basis(self) -> BasisModel {
        match self {
            SamplesModel::Lafortune => BasisModel::Lafortune,
            SamplesModel::Ggx => BasisModel::Ggx,
        }
    }
}

/// Which procedural object to build (`lab::synth::scenes::SceneKind`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneArg {
    /// A closed sphere with smooth low-frequency bumps; latitude–longitude atlas.
    Bumpy,
    /// A torus: strong self-shadowing and self-occlusion on its inner side; (φ, θ) atlas.
    Torus,
    /// The bumpy sphere's mesh, photographed with fine detail it lacks: small bumps,
    /// grooves and an engraving (the shading normals of a height field on the surface).
    Engraved,
    /// The bumpy sphere with four large, low-frequency lobes in unrelated directions: an
    /// outline that pins the camera pose from every side (silhouette registration of a
    /// near-sphere or a torus about its axis is ill-posed); same atlas and materials.
    Lumpy,
    /// The bumpy sphere with real relief (bumps and grooves rendered as a displaced fine
    /// mesh: parallax, self-shadowing, masking); scan.json gives the smooth base mesh.
    Displaced,
}

impl From<SceneArg> for SceneKind {
    fn from(s: SceneArg) -> SceneKind {
        match s {
            SceneArg::Bumpy => SceneKind::Bumpy,
            SceneArg::Torus => SceneKind::Torus,
            SceneArg::Engraved => SceneKind::Engraved,
            SceneArg::Lumpy => SceneKind::Lumpy,
            SceneArg::Displaced => SceneKind::Displaced,
        }
    }
}

/// The generator's flags ([`SynthOptions`], whose defaults they show).
#[derive(Args, Clone)]
pub struct SynthArgs {
    /// Which procedural object.
    #[arg(long, value_enum, default_value = "bumpy")]
    pub scene: SceneArg,
    /// Number of camera positions, spread over a sphere around the object.
    #[arg(long, default_value_t = SynthOptions::default().views)]
    pub views: usize,
    /// Number of light positions, spread over a larger sphere.
    #[arg(long, default_value_t = SynthOptions::default().lights)]
    pub lights: usize,
    /// Photographs per view: the light nearest the camera plus others on its side.
    #[arg(long, default_value_t = SynthOptions::default().lights_per_view)]
    pub lights_per_view: usize,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = SynthOptions::default().width)]
    pub width: u32,
    #[arg(long, default_value_t = SynthOptions::default().height)]
    pub height: u32,
    /// Atlas size (texture_size is atlas x atlas).
    #[arg(long, default_value_t = SynthOptions::default().atlas)]
    pub atlas: u32,
    /// Samples per pixel (rounded to a square grid, jittered).
    #[arg(long, default_value_t = SynthOptions::default().spp)]
    pub spp: usize,
    /// Relative multiplicative Gaussian noise per pixel and channel (0.02 = 2%).
    #[arg(long, default_value_t = SynthOptions::default().noise)]
    pub noise: f32,
    /// Random seed (jitter, noise, light pairing).
    #[arg(long, default_value_t = SynthOptions::default().seed)]
    pub seed: u64,
    /// Rotation of the camera spiral in turns: another value gives other viewpoints of
    /// the same object (held-out views).
    #[arg(long, default_value_t = SynthOptions::default().camera_turn)]
    pub camera_turn: f32,
    /// `--scene displaced`: rms height of the relief's bumps, scene units (grooves are
    /// 2.7 times as deep).
    #[arg(long, default_value_t = SynthOptions::default().relief_amplitude)]
    pub relief_amplitude: f32,
    /// `--scene displaced`: wavelength of the bumps, scene units (grooves 8 apart).
    #[arg(long, default_value_t = SynthOptions::default().relief_wavelength)]
    pub relief_wavelength: f32,
}

impl SynthArgs {
    pub fn options(&self) -> SynthOptions {
        SynthOptions {
            scene: self.scene.into(),
            views: self.views,
            lights: self.lights,
            lights_per_view: self.lights_per_view,
            width: self.width,
            height: self.height,
            atlas: self.atlas,
            spp: self.spp,
            noise: self.noise,
            seed: self.seed,
            camera_turn: self.camera_turn,
            relief_amplitude: self.relief_amplitude,
            relief_wavelength: self.relief_wavelength,
        }
    }
}

/// `synth --distortion-k1 ...`: render the photographs through a lens (SPEC's OpenCV
/// `distortion`, written into scan.json).
#[derive(Args, Clone, Copy, Debug, Default)]
pub struct LensArgs {
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distortion_k1: f64,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distortion_k2: f64,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distortion_p1: f64,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distortion_p2: f64,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distortion_k3: f64,
}

impl LensArgs {
    pub fn distortion(&self) -> crate::model::camera::Distortion {
        crate::model::camera::Distortion {
            k1: self.distortion_k1,
            k2: self.distortion_k2,
            p1: self.distortion_p1,
            p2: self.distortion_p2,
            k3: self.distortion_k3,
        }
    }
}

#[derive(Args)]
pub struct CalibrationSynthArgs {
    /// Also write photographs of mirror spheres under the scan's lights into
    /// OUT/calibration (calibration.json for calibrate-lights).
    #[arg(long)]
    pub mirror_spheres: bool,
    /// With --mirror-spheres: also a ring-flash photograph from every rig camera and
    /// OUT/calibration/calibration_flash.json, which omits the spheres (calibrate-lights
    /// finds them from those photographs).
    #[arg(long, requires = "mirror_spheres")]
    pub ring_flash: bool,
    /// Perturb the camera poses by DEG degrees and FRAC of their distance (true poses in
    /// ground_truth/cameras.json, object masks in silhouettes/).
    #[arg(long, value_name = "DEG,FRAC", value_parser = parse_pair)]
    pub perturb_poses: Option<(f64, f64)>,
}

pub fn parse_pair(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected two numbers A,B, got \"{s}\""))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| format!("\"{v}\" is not a finite number >= 0"))
    };
    Ok((parse(a)?, parse(b)?))
}

/// A count of at least 1 (e.g. `compare --repeat`): 0 would time nothing.
pub fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        Ok(_) => Err("must be at least 1".into()),
        Err(e) => Err(e.to_string()),
    }
}
