//! Exposure brackets merged into linear radiance (`lumifit hdr`): the camera's response
//! curve recovered after Debevec & Malik 1997 (or assumed linear, as for 16-bit images
//! developed from RAW), then per pixel a weighted mean of the brackets' radiance
//! estimates with saturated and underexposed readings weighted out.
//!
//! Units: a response curve maps a pixel level `z` to the exposure `E t` that produced
//! it, scaled so that the top level means `E t = 1` (a linear 8-bit camera's `z / 255`);
//! the merged radiance is `E` in those units per second of the sidecar's exposure times.

pub use crate::io::brackets::Bracket;

/// The inverse response: per channel, `inverse[c][z]` is the exposure `E t` of level `z`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Response {
    pub max_level: u16,
    pub inverse: [Vec<f64>; 3],
}

impl Response {
    /// `E t = z / max_level`.
    pub fn linear(max_level: u16) -> Response {
        let curve: Vec<f64> = (0..=max_level as u32)
            .map(|z| z as f64 / max_level as f64)
            .collect();
        Response {
            max_level,
            inverse: [curve.clone(), curve.clone(), curve],
        }
    }
}

/// Which readings count: levels at or below `low`, or at or above `high`, of the full
/// scale are weighted out (0.02 and 0.98 by default).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct MergeOptions {
    pub low: f64,
    pub high: f64,
    /// Weight λ of the smoothness term (the second derivative of the log curve in the
    /// log level, over the level squared); default 3000.
    pub smoothness: f64,
    /// Pixels sampled for the response recovery; default 20000.
    pub samples: usize,
    /// Readings within this many pixels (a square) of a saturated reading of the same
    /// bracket are weighted out too; default 2. JPEG compression (and a camera's
    /// sharpening) spreads a clipped highlight into its neighbours, so a clipped pixel
    /// can read a few levels under saturation: as a radiance it is far too low, and in
    /// the response recovery it bends the top of the curve (quality-95 JPEG brackets:
    /// a 9% error in the recovered scale). 0 turns it off.
    pub clip_margin: usize,
}

impl Default for MergeOptions {
    fn default() -> Self {
        MergeOptions {
            low: 0.02,
            high: 0.98,
            smoothness: 3000.0,
            samples: 20000,
            clip_margin: 2,
        }
    }
}

/// Debevec–Malik's hat weight of a level, zero outside `(low, high)` of the full scale.
pub fn weight(z: u16, max_level: u16, options: &MergeOptions) -> f64 {
    let x = z as f64 / max_level as f64;
    if x <= options.low || x >= options.high {
        return 0.0;
    }
    let mid = 0.5 * (options.low + options.high);
    let half = 0.5 * (options.high - options.low);
    1.0 - ((x - mid) / half).abs() + 1e-3
}

/// Per pixel, whether some reading (any channel) within `options.clip_margin` pixels
/// is at or above `options.high` of full scale: readings there get no weight.
pub fn near_clipped(bracket: &Bracket, options: &MergeOptions) -> Vec<bool> {
    let (w, h) = (bracket.width, bracket.height);
    let limit = options.high * bracket.max_level as f64;
    let clipped: Vec<bool> = bracket
        .pixels
        .iter()
        .map(|p| p.iter().any(|&z| z as f64 >= limit))
        .collect();
    let r = options.clip_margin;
    if r == 0 || !clipped.iter().any(|&c| c) {
        return clipped;
    }
    // A square dilation, separably: rows, then columns.
    let mut rows = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = clipped[y * w + x0..=y * w + x1].iter().any(|&c| c);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (y0..=y1).any(|yy| rows[yy * w + x]);
        }
    }
    out
}

/// Check a set of brackets of one photograph: same size and bit depth, distinct
/// exposures. The error says which bracket and what.
pub fn check_brackets(brackets: &[Bracket], names: &[String]) -> Result<(), String> {
    let Some(first) = brackets.first() else {
        return Err("no brackets".into());
    };
    if brackets.len() < 2 {
        return Err(format!(
            "{}: a single bracket cannot be merged; give at least 2 exposures",
            names[0]
        ));
    }
    for (b, name) in brackets.iter().zip(names) {
        if (b.width, b.height) != (first.width, first.height) {
            return Err(format!(
                "{name} is {}x{} but {} is {}x{}: the brackets of one photograph must have one size",
                b.width, b.height, names[0], first.width, first.height
            ));
        }
        if b.max_level != first.max_level {
            return Err(format!(
                "{name} has levels up to {} but {} up to {}: mixed bit depths",
                b.max_level, names[0], first.max_level
            ));
        }
        if !(b.exposure.is_finite() && b.exposure > 0.0) {
            return Err(format!(
                "{name}: exposure {} s must be finite and > 0",
                b.exposure
            ));
        }
    }
    for i in 0..brackets.len() {
        for j in i + 1..brackets.len() {
            let (a, b) = (brackets[i].exposure, brackets[j].exposure);
            if (a - b).abs() <= 1e-9 * a.max(b) {
                return Err(format!(
                    "{} and {} have the same exposure {a} s: identical exposures add no range",
                    names[i], names[j]
                ));
            }
        }
    }
    Ok(())
}

/// Recover an 8-bit camera's inverse response from sets of brackets (each set one
/// scene, brackets of the same size): Debevec & Malik's least squares on the log exposure
/// `g(z) = ln(E t)` of each level and the log radiance of sampled pixels, hat-weighted,
/// with a smoothness prior on the second derivative of `g` in `ln z` (JPEG brackets
/// are noisy enough to need a strong prior, and one in `z` bends a power-law curve),
/// solved per channel; scaled so that the top level means `E t = 1`. The samples are
/// spread over the sets and, within each, over pixels on a regular grid whose brackets
/// are not all clipped; readings near a clipped one are left out ([`near_clipped`]).
pub fn recover_response(sets: &[Vec<Bracket>], options: &MergeOptions) -> Result<Response, String> {
    let max_level = sets
        .first()
        .and_then(|s| s.first())
        .map(|b| b.max_level)
        .ok_or("no brackets to recover a response from")?;
    if max_level != 255 {
        return Err(format!(
            "response recovery needs 8-bit brackets (levels up to 255), these go up to {max_level}; 16-bit images developed from RAW are linear: use the linear response"
        ));
    }
    let levels = 256usize;
    let near: Vec<Vec<Vec<bool>>> = sets
        .iter()
        .map(|set| set.iter().map(|b| near_clipped(b, options)).collect())
        .collect();
    // (set, pixel) samples.
    let per_set = options.samples.div_ceil(sets.len()).max(1);
    let mut samples: Vec<(usize, usize)> = Vec::new();
    for (s, set) in sets.iter().enumerate() {
        let n = set[0].pixels.len();
        let useful: Vec<usize> = (0..n)
            .filter(|&p| {
                set.iter().zip(&near[s]).any(|(b, near)| {
                    !near[p]
                        && b.pixels[p]
                            .iter()
                            .all(|&z| weight(z, max_level, options) > 0.0)
                })
            })
            .collect();
        let step = (useful.len() / per_set).max(1);
        samples.extend(useful.iter().step_by(step).take(per_set).map(|&p| (s, p)));
    }
    if samples.len() < 16 {
        return Err(format!(
            "only {} pixels are well exposed in some bracket; cannot recover a response",
            samples.len()
        ));
    }
    let mut inverse: [Vec<f64>; 3] = Default::default();
    for (c, out) in inverse.iter_mut().enumerate() {
        // Normal equations of the weighted least squares in the curve alone: each
        // sample's log radiance appears only in its own readings' residuals, so it is
        // eliminated in closed form (its weighted mean estimate), which leaves a
        // 256-unknown system however many pixels are sampled.
        let mut ata = vec![0.0f64; levels * levels];
        let mut atb = vec![0.0f64; levels];
        let mut add = |row: &[(usize, f64)], rhs: f64| {
            for &(i, a) in row {
                atb[i] += a * rhs;
                for &(j, b) in row {
                    ata[i * levels + j] += a * b;
                }
            }
        };
        let mut seen = vec![0usize; levels];
        let mut readings: Vec<(usize, f64, f64)> = Vec::new();
        let mut row: Vec<(usize, f64)> = Vec::new();
        for &(s, p) in &samples {
            readings.clear();
            for (b, near) in sets[s].iter().zip(&near[s]) {
                let z = b.pixels[p][c];
                let w = weight(z, max_level, options);
                if w > 0.0 && !near[p] {
                    seen[z as usize] += 1;
                    readings.push((z as usize, w, b.exposure.ln()));
                }
            }
            // Residuals w_j (g(z_j) - ln E - ln t_j) with ln E at its optimum
            // sum_i a_i (g(z_i) - ln t_i), a_i = w_i^2 / sum w^2.
            let total: f64 = readings.iter().map(|r| r.1 * r.1).sum();
            if readings.len() < 2 {
                continue;
            }
            let mean_log_t: f64 = readings.iter().map(|r| r.1 * r.1 * r.2).sum::<f64>() / total;
            for &(z, w, log_t) in &readings {
                row.clear();
                row.push((z, w));
                row.extend(
                    readings
                        .iter()
                        .map(|&(zi, wi, _)| (zi, -w * wi * wi / total)),
                );
                add(&row, w * (log_t - mean_log_t));
            }
        }
        // The curve is fixed up to a constant: pin the middle level, shift afterwards.
        add(&[(levels / 2, 1.0)], 0.0);
        for z in 1..levels - 1 {
            let w = options.smoothness * weight(z as u16, max_level, options).max(1e-2);
            if z == 1 {
                add(&[(z - 1, w), (z, -2.0 * w), (z + 1, w)], 0.0);
                continue;
            }
            // The second derivative of g in ln z (zero for a power law E t ∝ z^γ),
            // over z^2: the same scale as the second difference in z at high levels.
            let (hm, hp) = (
                (z as f64 / (z - 1) as f64).ln(),
                ((z + 1) as f64 / z as f64).ln(),
            );
            let k = 2.0 / (hm + hp) / (z * z) as f64 * w;
            add(
                &[
                    (z - 1, k / hm),
                    (z, -k * (1.0 / hm + 1.0 / hp)),
                    (z + 1, k / hp),
                ],
                0.0,
            );
        }
        let all: Vec<usize> = (0..levels).collect();
        let g = crate::math::linalg::solve_spd(&ata, &atb, levels, &all)
            .ok_or("the response's least squares is singular (too few distinct levels seen)")?;
        let distinct = seen.iter().filter(|&&n| n > 0).count();
        if distinct < 32 {
            return Err(format!(
                "only {distinct} distinct well-exposed levels seen in channel {c}; cannot recover a response"
            ));
        }
        let g = extend_top(g, &seen);
        let top = g[levels - 1];
        *out = (0..levels)
            .map(|z| if z == 0 { 0.0 } else { (g[z] - top).exp() })
            .collect();
        // A response is monotonic; the fit of a noisy camera can wobble at the ends.
        for z in 1..levels {
            if out[z] < out[z - 1] {
                out[z] = out[z - 1];
            }
        }
    }
    Ok(Response { max_level, inverse })
}

/// Readings a level needs for its place on the recovered curve to count as measured.
const MEASURED_LEVEL: usize = 10;

/// The recovered log curve `g` above the highest measured level (`seen`: readings per
/// level) continued as the power law of its last 15% (`g` linear in `ln z`). The top
/// level sets the unit, and a channel that is never bright short of clipping (the green
/// of a reddish object under white highlights) has its top only extrapolated: the
/// smoothness term alone continues `g` as a straight line in `z`, which overstates a
/// gamma-like curve's top (by 5% from level 200 for a gamma of 2.2).
fn extend_top(mut g: Vec<f64>, seen: &[usize]) -> Vec<f64> {
    let levels = g.len();
    let Some(hi) = (1..levels).rev().find(|&z| seen[z] >= MEASURED_LEVEL) else {
        return g;
    };
    let lo = ((hi as f64 * 0.85).round() as usize).max(1);
    if hi + 1 >= levels || lo >= hi {
        return g;
    }
    let slope = (g[hi] - g[lo]) / ((hi as f64).ln() - (lo as f64).ln());
    let base = g[hi];
    for (z, v) in g.iter_mut().enumerate().skip(hi + 1) {
        *v = base + slope * (z as f64 / hi as f64).ln();
    }
    g
}

/// One merged photograph: linear radiance, and which pixels were saturated in every
/// bracket (in any channel; their value is only a lower bound).
#[derive(Clone, Debug)]
pub struct Merged {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[f32; 3]>,
    pub saturated: Vec<bool>,
    pub saturated_pixels: usize,
    /// Pixels underexposed in every bracket (in any channel): their value comes from the
    /// longest exposure alone.
    pub dark_pixels: usize,
}

/// Merge the brackets of one photograph (checked by [`check_brackets`]).
pub fn merge(brackets: &[Bracket], response: &Response, options: &MergeOptions) -> Merged {
    let (width, height) = (brackets[0].width, brackets[0].height);
    let shortest = brackets
        .iter()
        .min_by(|a, b| a.exposure.total_cmp(&b.exposure))
        .unwrap();
    let longest = brackets
        .iter()
        .max_by(|a, b| a.exposure.total_cmp(&b.exposure))
        .unwrap();
    let max_level = response.max_level;
    let near: Vec<Vec<bool>> = brackets.iter().map(|b| near_clipped(b, options)).collect();
    let mut rgb = vec![[0.0f32; 3]; width * height];
    let mut saturated = vec![false; width * height];
    let (mut saturated_pixels, mut dark_pixels) = (0, 0);
    for p in 0..width * height {
        let (mut sat, mut dark) = (false, false);
        for c in 0..3 {
            // Readings near a clipped one count only where no bracket has another.
            let estimate = |skip_near: bool| {
                let (mut sum, mut wsum) = (0.0f64, 0.0f64);
                for (b, near) in brackets.iter().zip(&near) {
                    let z = b.pixels[p][c];
                    if skip_near && near[p] {
                        continue;
                    }
                    let w = weight(z, max_level, options);
                    sum += w * response.inverse[c][z as usize] / b.exposure;
                    wsum += w;
                }
                (sum, wsum)
            };
            let (mut sum, mut wsum) = estimate(true);
            if wsum <= 0.0 {
                (sum, wsum) = estimate(false);
            }
            let value = if wsum > 0.0 {
                sum / wsum
            } else if shortest.pixels[p][c] as f64 >= options.high * max_level as f64 {
                sat = true;
                response.inverse[c][shortest.pixels[p][c] as usize] / shortest.exposure
            } else {
                dark = true;
                response.inverse[c][longest.pixels[p][c] as usize] / longest.exposure
            };
            rgb[p][c] = value as f32;
        }
        saturated[p] = sat;
        saturated_pixels += sat as usize;
        dark_pixels += dark as usize;
    }
    Merged {
        width,
        height,
        rgb,
        saturated,
        saturated_pixels,
        dark_pixels,
    }
}

/// How the response is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ResponseChoice {
    /// The sidecar's `response`, else recover for 8-bit and linear for 16-bit brackets.
    Auto,
    Recover,
    Linear,
}

/// What [`merge_brackets`] did, per photograph and in all.
#[derive(Clone, Debug, serde::Serialize)]
pub struct HdrReport {
    pub response: &'static str,
    pub max_level: u16,
    pub photographs: Vec<HdrPhotograph>,
    pub seconds: f64,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct HdrPhotograph {
    pub out: String,
    pub brackets: usize,
    pub saturated_pixels: usize,
    pub dark_pixels: usize,
    /// Brackets whose exposure time came from the file's EXIF (the sidecar gave none).
    pub exposures_from_exif: usize,
    /// The mask written (relative to the scan), where some pixel was saturated in every
    /// bracket.
    pub mask: Option<String>,
}

/// Sets of brackets the response is recovered from (the first photographs): enough
/// levels and scenes, without holding every photograph's brackets in memory.
const RECOVERY_SETS: usize = 8;

/// The mask of an output image: `masks/<stem>.png` beside the scan's images.
fn mask_name(out: &str) -> String {
    let file = out.rsplit(['/', '\\']).next().unwrap_or(out);
    let stem = file.rsplit_once('.').map_or(file, |(s, _)| s);
    format!("masks/{stem}.png")
}

/// Merge every photograph of a brackets sidecar into `scan_dir` (EXR at each `out`,
/// masks of pixels saturated in every bracket in `masks/`), one photograph's brackets in
/// memory at a time; where `scan_dir/scan.json` lists an output image, its entry gets the
/// mask. `on_step(done, total)` reports progress (recovery, then one step per photograph).
pub fn merge_brackets(
    sidecar: &std::path::Path,
    scan_dir: &std::path::Path,
    choice: ResponseChoice,
    options: &MergeOptions,
    mut on_step: impl FnMut(usize, usize),
) -> Result<HdrReport, crate::io::error::Error> {
    use crate::io::brackets::{read_bracket, read_brackets_file, write_mask_png, ExposureSource};
    use crate::io::error::ScanError;
    let start = std::time::Instant::now();
    let (file, dir) = read_brackets_file(sidecar)?;
    let invalid = |path: &std::path::Path, problem: String| ScanError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    let load = |k: usize| -> Result<(Vec<Bracket>, usize), ScanError> {
        let photo = &file.photographs[k];
        let names: Vec<String> = photo
            .brackets
            .iter()
            .map(|b| dir.join(&b.file).display().to_string())
            .collect();
        let read = photo
            .brackets
            .iter()
            .map(|b| read_bracket(&dir.join(&b.file), b.exposure))
            .collect::<Result<Vec<_>, _>>()?;
        let from_exif = read
            .iter()
            .filter(|(_, s)| *s == ExposureSource::Exif)
            .count();
        let brackets: Vec<Bracket> = read.into_iter().map(|(b, _)| b).collect();
        check_brackets(&brackets, &names)
            .map_err(|p| invalid(sidecar, format!("photograph {}: {p}", photo.out)))?;
        Ok((brackets, from_exif))
    };
    let total = file.photographs.len();
    let (first, _) = load(0)?;
    let max_level = first[0].max_level;
    let recover = match choice {
        ResponseChoice::Recover => true,
        ResponseChoice::Linear => false,
        ResponseChoice::Auto => match file.response.as_deref() {
            Some("recover") => true,
            Some(_) => false,
            None => max_level == 255,
        },
    };
    let response = if recover {
        let mut sets = vec![first];
        for k in 1..total.min(RECOVERY_SETS) {
            sets.push(load(k)?.0);
        }
        recover_response(&sets, options).map_err(|p| invalid(sidecar, p))?
    } else {
        Response::linear(max_level)
    };
    let mut photographs = Vec::with_capacity(total);
    for (k, photo) in file.photographs.iter().enumerate() {
        let (brackets, exposures_from_exif) = load(k)?;
        if brackets[0].max_level != max_level {
            return Err(invalid(
                sidecar,
                format!(
                    "photograph {}: levels up to {}, the first photograph's up to {max_level}: mixed bit depths",
                    photo.out, brackets[0].max_level
                ),
            )
            .into());
        }
        let merged = merge(&brackets, &response, options);
        crate::io::exr::write_exr_rgb(
            &scan_dir.join(&photo.out),
            merged.width,
            merged.height,
            &merged.rgb,
        )?;
        let mask = if merged.saturated_pixels > 0 {
            let name = mask_name(&photo.out);
            let usable: Vec<bool> = merged.saturated.iter().map(|s| !s).collect();
            write_mask_png(&scan_dir.join(&name), merged.width, merged.height, &usable)?;
            Some(name)
        } else {
            None
        };
        photographs.push(HdrPhotograph {
            out: photo.out.clone(),
            brackets: brackets.len(),
            saturated_pixels: merged.saturated_pixels,
            dark_pixels: merged.dark_pixels,
            exposures_from_exif,
            mask,
        });
        on_step(k + 1, total);
    }
    let json = scan_dir.join("scan.json");
    if json.is_file() && photographs.iter().any(|p| p.mask.is_some()) {
        let masks: std::collections::BTreeMap<&str, &str> = photographs
            .iter()
            .filter_map(|p| p.mask.as_deref().map(|m| (p.out.as_str(), m)))
            .collect();
        crate::io::scan::update_scan_json(&json, |value| {
            if let Some(images) = value.get_mut("images").and_then(|v| v.as_array_mut()) {
                for entry in images {
                    let file = entry
                        .get("file")
                        .and_then(|f| f.as_str())
                        .map(str::to_string);
                    if let Some(mask) = file.as_deref().and_then(|f| masks.get(f)) {
                        entry["mask"] = serde_json::json!(mask);
                    }
                }
            }
            Ok(())
        })?;
    }
    Ok(HdrReport {
        response: if recover { "recovered" } else { "linear" },
        max_level,
        photographs,
        seconds: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brackets_of(
        radiance: &[f64],
        exposures: &[f64],
        curve: impl Fn(f64) -> f64,
    ) -> Vec<Bracket> {
        exposures
            .iter()
            .map(|&t| Bracket {
                exposure: t,
                width: radiance.len(),
                height: 1,
                max_level: 255,
                pixels: radiance
                    .iter()
                    .map(|&e| {
                        let z = (255.0 * curve((e * t).min(1.0))).round() as u16;
                        [z, z, z]
                    })
                    .collect(),
            })
            .collect()
    }

    #[test]
    fn recovers_a_gamma_curve_and_merges_back() {
        let radiance: Vec<f64> = (0..2000).map(|i| 0.02 * 1.003f64.powi(i)).collect();
        let exposures = [0.05, 0.2, 0.8, 3.2, 12.8];
        let gamma = |x: f64| x.powf(1.0 / 2.2);
        let set = brackets_of(&radiance, &exposures, gamma);
        let response =
            recover_response(std::slice::from_ref(&set), &MergeOptions::default()).unwrap();
        for z in [40usize, 128, 200, 240] {
            let truth = (z as f64 / 255.0).powf(2.2);
            let got = response.inverse[0][z];
            assert!(
                (got / truth - 1.0).abs() < 0.03,
                "level {z}: {got} vs {truth}"
            );
        }
        let merged = merge(&set, &response, &MergeOptions::default());
        let mut errors: Vec<f64> = radiance
            .iter()
            .zip(&merged.rgb)
            .filter(|(e, _)| **e * exposures[0] < 0.98)
            .map(|(e, m)| (m[0] as f64 / e - 1.0).abs())
            .collect();
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        assert!(median < 0.01, "median relative error {median}");
    }

    #[test]
    fn bad_brackets_are_named() {
        let a = brackets_of(&[0.5; 4], &[0.1, 0.1], |x| x);
        let names = vec!["a.png".to_string(), "b.png".to_string()];
        assert!(check_brackets(&a, &names)
            .unwrap_err()
            .contains("same exposure"));
        let mut b = brackets_of(&[0.5; 4], &[0.1, 0.2], |x| x);
        b[1].width = 2;
        b[1].height = 2;
        let e = check_brackets(&b, &names).unwrap_err();
        assert!(e.contains("b.png is 2x2") && e.contains("one size"), "{e}");
    }
}
