//! `report.html`: the fit for a person — maps with colour bars and legends, the basis
//! BRDFs with polar plots of their lobes, photographs beside re-renderings and error
//! images, the held-out validation error (when `report.json` has `validation`), seconds
//! per stage and warnings. One file, images inlined, readable offline.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine;

use crate::fit::pipeline::Prepared;
use crate::fit::{FitError, FitOptions, FitOutcome};
use crate::io::error::ExportError;
use crate::io::png::{cluster_palette, srgb8, viridis, RgbImage};
use crate::io::scan::Scan;
use crate::io::textures::{png8, Channels};
use crate::model::atlas::NO_TEXEL;
use crate::model::lafortune::{Lafortune, SampleGeometry};

/// A photograph and the fit's rendering of it at one exposure, tonemapped: what a preview
/// PNG shows and the report's row of it is made from.
pub(crate) struct Rerendering<'a> {
    pub photo: &'a crate::model::photo::Photo,
    pub rendered: &'a [[f32; 3]],
    /// [`crate::io::png::exposure`] of the photograph.
    pub scale: f32,
    pub photo_image: RgbImage,
    pub rendered_image: RgbImage,
}

/// The report's row for preview `i` (photograph `k`): the photograph, its re-rendering and
/// their difference, from the rendering the preview PNG was made of (rendered once).
pub(crate) fn rerendering_row(
    out: &Path,
    scan: &Scan,
    i: usize,
    k: usize,
    shown: &Rerendering,
) -> Result<String, FitError> {
    let path = out.join("report.html");
    let entry = &scan.images[k];
    let camera = &scan.cameras[entry.camera];
    let light = &scan.lights[entry.light];
    let mut html = String::new();
    let (photo, rendered, scale) = (shown.photo, shown.rendered, shown.scale);
    let (w, h) = (photo.width, photo.height);
    let lum = |p: &[f32; 3]| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
    let reference = 0.9 / scale;
    let diff_range = 0.2f32;
    let mut diff = RgbImage::new(w, h, [0, 0, 0]);
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for p in 0..w * h {
        let d = (lum(&rendered[p]) - lum(&photo.rgb[p])).abs();
        if photo.rgb[p] != [0.0; 3] || rendered[p] != [0.0; 3] {
            diff.pixels[p] = viridis(d / reference / diff_range);
        }
        for ch in 0..3 {
            num += ((rendered[p][ch] - photo.rgb[p][ch]) as f64).powi(2);
            den += (photo.rgb[p][ch] as f64).powi(2);
        }
    }
    let _ = write!(
        html,
        "<div><figure><img src=\"{}\" alt=\"photograph\"><figcaption>photograph {} ({}, {})</figcaption></figure>\
<figure><img src=\"{}\" alt=\"re-rendering\"><figcaption>re-rendering: relative RMS {:.2}%</figcaption></figure>\
<figure><img src=\"{}\" alt=\"difference\"><figcaption>|render − photo| {}</figcaption></figure></div>",
        data_uri(&shown.photo_image, &path)?,
        esc(&entry.name),
        esc(&camera.id),
        esc(&light.id),
        data_uri(&shown.rendered_image, &path)?,
        100.0 * (num / den.max(1e-300)).sqrt(),
        data_uri(&diff, &path)?,
        colour_bar(0.0, 100.0 * diff_range as f64, "% of the p99 luminance", &format!("cb_diff{i}"))
    );
    Ok(html)
}

fn data_uri(img: &RgbImage, path: &Path) -> Result<String, ExportError> {
    let values: Vec<f32> = img
        .pixels
        .iter()
        .flat_map(|p| p.map(|v| v as f32 / 255.0))
        .collect();
    let bytes =
        png8(img.width, img.height, Channels::Rgb, &values).map_err(|source| ExportError::Png {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    ))
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A horizontal viridis colour bar from `lo` to `hi` with a unit label.
fn colour_bar(lo: f64, hi: f64, unit: &str, id: &str) -> String {
    let mut stops = String::new();
    for i in 0..=10 {
        let t = i as f32 / 10.0;
        let [r, g, b] = viridis(t);
        let _ = write!(
            stops,
            "<stop offset=\"{t}\" stop-color=\"rgb({r},{g},{b})\"/>"
        );
    }
    let mid = 0.5 * (lo + hi);
    format!(
        "<svg width=\"260\" height=\"34\" viewBox=\"0 0 260 34\"><defs><linearGradient id=\"{id}\">{stops}</linearGradient></defs>\
<rect x=\"10\" y=\"2\" width=\"240\" height=\"12\" fill=\"url(#{id})\"/>\
<text x=\"10\" y=\"28\" font-size=\"10\">{lo}</text><text x=\"130\" y=\"28\" font-size=\"10\" text-anchor=\"middle\">{mid}</text>\
<text x=\"250\" y=\"28\" font-size=\"10\" text-anchor=\"end\">{hi}</text></svg> {unit}",
        lo = trim(lo),
        mid = trim(mid),
        hi = trim(hi),
        unit = esc(unit)
    )
}

fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s.is_empty() || s == "-" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// The lobe in the plane of incidence: for `w_i` at 0°, 30° and 60°, the polar curve
/// `r(θ_o) = f_r · cos θ_o` (luminance), θ_o from −90° to 90°, scaled to the plot.
fn polar_plot(brdf: &Lafortune) -> String {
    let lum = |f: [f64; 3]| 0.2126 * f[0] + 0.7152 * f[1] + 0.0722 * f[2];
    let incidences = [0.0f64, 30.0, 60.0];
    let colours = ["#1f77b4", "#d62728", "#2ca02c"];
    let steps = 181;
    let mut curves = Vec::new();
    let mut peak = 0.0f64;
    for &ti in &incidences {
        let ti = ti.to_radians();
        let wi = [-ti.sin(), 0.0, ti.cos()];
        let pts: Vec<(f64, f64)> = (0..steps)
            .map(|s| {
                let to = (-90.0 + 180.0 * s as f64 / (steps - 1) as f64).to_radians();
                let wo = [to.sin(), 0.0, to.cos()];
                let v = lum(brdf.eval(&SampleGeometry::from_local(wi, wo))) * to.cos().max(0.0);
                peak = peak.max(v);
                (to, v)
            })
            .collect();
        curves.push(pts);
    }
    let (cx, cy, r) = (100.0, 105.0, 95.0);
    let mut svg = format!(
        "<svg width=\"200\" height=\"115\" viewBox=\"0 0 200 115\"><path d=\"M {} {cy} A {r} {r} 0 0 1 {} {cy}\" fill=\"none\" stroke=\"#bbb\"/><line x1=\"{cx}\" y1=\"{cy}\" x2=\"{cx}\" y2=\"{}\" stroke=\"#ddd\"/>",
        cx - r,
        cx + r,
        cy - r
    );
    for (pts, colour) in curves.iter().zip(colours) {
        let mut d = String::new();
        for (i, (to, v)) in pts.iter().enumerate() {
            let rr = r * v / peak.max(1e-30);
            let (x, y) = (cx + rr * to.sin(), cy - rr * to.cos());
            let _ = write!(d, "{}{x:.1} {y:.1} ", if i == 0 { "M" } else { "L" });
        }
        let _ = write!(
            svg,
            "<path d=\"{d}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\"/>"
        );
    }
    let _ = write!(
        svg,
        "<text x=\"2\" y=\"10\" font-size=\"9\">max f·cos = {}</text></svg>",
        trim(peak)
    );
    svg
}

/// Atlas pictures of the report: (title, image, legend HTML).
fn atlas_maps(prepared: &Prepared, outcome: &FitOutcome) -> Vec<(&'static str, RgbImage, String)> {
    let maps = &outcome.maps;
    let (w, h, k) = (maps.width, maps.height, maps.clusters);
    let none = crate::fit::NO_SURFACE;
    let atlas = &prepared.atlas;
    let lt = &prepared.lumitexels;
    let palette = cluster_palette();
    let mut clusters = RgbImage::new(w, h, none);
    let mut samples = RgbImage::new(w, h, none);
    let mut state = RgbImage::new(w, h, none);
    let mut residual = RgbImage::new(w, h, none);
    let max_samples = (0..lt.texel_count())
        .map(|t| lt.samples_of(t))
        .max()
        .unwrap_or(1)
        .max(1);
    let (count, st, _) =
        crate::fit::confidence::confidence_channels(atlas, lt, &outcome.projection, maps);
    let state_colours = [[200, 40, 40], [230, 170, 40], [60, 160, 90]];
    let rel_max = 0.1f64;
    let mut rel = vec![0.0f64; w * h];
    for (t, texel) in atlas.texels.iter().enumerate() {
        let cell = atlas.cell(texel);
        let range = lt.range(t);
        let mean_sq: f64 = range
            .clone()
            .map(|s| lt.r[s].iter().map(|v| (*v as f64).powi(2)).sum::<f64>())
            .sum::<f64>()
            / range.len().max(1) as f64;
        rel[cell] = (maps.error[cell] as f64 / mean_sq.max(1e-30)).sqrt();
    }
    for cell in 0..w * h {
        if atlas.index[cell] == NO_TEXEL {
            continue;
        }
        let wts = maps.weights_at(cell);
        clusters.pixels[cell] = if wts.iter().all(|&v| v == 0.0) {
            [0, 0, 0]
        } else {
            let best = (0..k)
                .max_by(|&a, &b| wts[a].total_cmp(&wts[b]))
                .unwrap_or(0);
            palette[best % palette.len()]
        };
        samples.pixels[cell] = if count[cell] == 0.0 {
            [0, 0, 0]
        } else {
            viridis(count[cell] / max_samples as f32)
        };
        state.pixels[cell] = state_colours[st[cell] as usize];
        residual.pixels[cell] = viridis((rel[cell] / rel_max) as f32);
    }
    let mut albedo = RgbImage::new(w, h, none);
    for cell in 0..w * h {
        if atlas.index[cell] == NO_TEXEL {
            continue;
        }
        let wts = maps.weights_at(cell);
        albedo.pixels[cell] = [0, 1, 2].map(|c| {
            srgb8(
                (0..k)
                    .map(|m| wts[m] * outcome.materials[m].rho_d[c] as f32)
                    .sum(),
            )
        });
    }
    let mut normals = RgbImage::new(w, h, none);
    for cell in 0..w * h {
        if atlas.index[cell] != NO_TEXEL {
            normals.pixels[cell] = maps.normals[cell].map(|v| ((v * 0.5 + 0.5) * 255.0) as u8);
        }
    }
    let swatch = |c: [u8; 3], label: &str| {
        format!(
            "<span class=\"sw\" style=\"background:rgb({},{},{})\"></span>{} ",
            c[0],
            c[1],
            c[2],
            esc(label)
        )
    };
    let cluster_legend: String = (0..k)
        .map(|c| {
            let p = palette[c % palette.len()];
            format!(
                "<span class=\"sw\" style=\"background:rgb({},{},{})\"></span>basis {c} ",
                p[0], p[1], p[2]
            )
        })
        .collect::<String>()
        + "<span class=\"sw\" style=\"background:#000\"></span>no weights <span class=\"sw\" style=\"background:rgb(40,40,40)\"></span>no surface";
    let state_legend = format!(
        "{}{}{}",
        swatch(state_colours[0], "0 empty (no sample)"),
        swatch(state_colours[1], "1 filled from neighbours"),
        swatch(state_colours[2], "2 fitted")
    );
    vec![
        (
            "Basis BRDF with the largest weight",
            clusters,
            cluster_legend,
        ),
        (
            "Albedo (blended ρ_d, sRGB)",
            albedo,
            "colour = Σ w<sub>c</sub> ρ<sub>d,c</sub>, sRGB-encoded; black: no weights".into(),
        ),
        (
            "Texel error: relative RMS of the projected BRDF",
            residual,
            colour_bar(0.0, 100.0 * rel_max, "%", "cb_res"),
        ),
        (
            "Samples per texel",
            samples,
            colour_bar(0.0, max_samples as f64, "samples", "cb_samples") + " black: none",
        ),
        ("Confidence state (confidence.exr)", state, state_legend),
        (
            "Fitted normals (mesh coordinates, n·0.5+0.5)",
            normals,
            "R = x, G = y, B = z of the unit shading normal".into(),
        ),
    ]
}

/// Write `out/report.html` (before `report.json`, which stays the last file).
pub fn write_report_html(
    out: &Path,
    prepared: &Prepared,
    outcome: &FitOutcome,
    options: &FitOptions,
    rerenderings: &[String],
) -> Result<PathBuf, FitError> {
    let path = out.join("report.html");
    let report = serde_json::to_value(&outcome.report).map_err(|source| ExportError::Json {
        path: path.clone(),
        source,
    })?;
    let r = &outcome.report;
    let mut html = String::new();
    html += "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>lumifit fit report</title><style>\
body{font:14px/1.4 sans-serif;margin:20px;max-width:1500px;color:#222}h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;margin:6px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right;vertical-align:middle}th{background:#f2f2f2}\
td.l,th.l{text-align:left}.maps{display:flex;flex-wrap:wrap;gap:18px}.map{width:300px}.map img{width:300px;image-rendering:pixelated;border:1px solid #999}\
.sw{display:inline-block;width:12px;height:12px;border:1px solid #555;margin:0 3px 0 8px;vertical-align:middle}.views img{height:240px;border:1px solid #999}\
.warn{color:#a00}.views figure{display:inline-block;margin:4px}figcaption{font-size:12px}</style></head><body>";
    let _ = write!(
        html,
        "<h1>lumifit fit report</h1><p>scan <code>{}</code> · lumifit {} · backend {} · visibility {:?}</p>",
        esc(&r.scan.display().to_string()),
        r.lumifit,
        esc(&r.backend),
        r.visibility
    );
    // Counts and validation
    let c = &r.counts;
    let _ = write!(
        html,
        "<h2>Summary</h2><table><tr><th class=l>basis BRDFs</th><td>{}</td></tr><tr><th class=l>images</th><td>{}</td></tr>\
<tr><th class=l>samples</th><td>{}</td></tr><tr><th class=l>texels covered</th><td>{}</td></tr><tr><th class=l>texels with samples</th><td>{}</td></tr>\
<tr><th class=l>texels shaping the basis (≥ {} samples)</th><td>{}</td></tr><tr><th class=l>texels filled from neighbours</th><td>{}</td></tr>\
<tr><th class=l>texels without samples</th><td>{}</td></tr><tr><th class=l>bad pixels</th><td>{}</td></tr></table>",
        c.clusters,
        c.images,
        c.samples,
        c.texels_covered,
        c.texels_with_samples,
        options.min_fit_samples,
        c.texels_fitted,
        c.texels_projection_fallback,
        c.texels_without_samples,
        c.bad_pixels
    );
    html += "<h2>Held-out validation</h2>";
    match report.get("validation") {
        Some(v) if !v.is_null() => {
            let num = |k: &str| v.get(k).and_then(|x| x.as_f64());
            let _ = write!(
                html,
                "<p>Re-rendering error of {} held-out photographs in {} sets ({}% of the scan each, not fitted): <b>{}</b> relative RMS over the object pixels of observed surface.</p>",
                num("images").map_or("?".into(), trim),
                v.get("folds").and_then(|f| f.as_array()).map_or(1, |f| f.len()),
                num("fraction").map_or("?".into(), |f| trim(100.0 * f)),
                num("rel_rmse").map_or("?".into(), |e| format!("{:.2}%", 100.0 * e)),
            );
            if let Some(folds) = v.get("folds").and_then(|f| f.as_array()) {
                html += "<table><tr><th>held-out cameras</th><th>photographs</th><th>error</th><th>pixels of unobserved surface</th></tr>";
                for f in folds {
                    let cameras: Vec<&str> = f
                        .get("cameras")
                        .and_then(|c| c.as_array())
                        .map(|c| c.iter().filter_map(|x| x.as_str()).collect())
                        .unwrap_or_default();
                    let get = |k: &str| f.get(k).and_then(|x| x.as_f64());
                    let _ = write!(
                        html,
                        "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                        esc(&if cameras.is_empty() { "single photographs".to_string() } else { cameras.join(", ") }),
                        get("images").map_or("?".into(), trim),
                        get("rel_rmse").map_or("?".into(), |e| format!("{:.2}%", 100.0 * e)),
                        get("unobserved").map_or("?".into(), |e| format!("{:.1}%", 100.0 * e)),
                    );
                }
                html += "</table>";
            }
        }
        _ => html += "<p>This fit held out no photographs (report.json has no <code>validation</code>); the re-renderings below are of fitted photographs.</p>",
    }
    // Warnings
    let mut warnings: Vec<String> = Vec::new();
    if c.texels_without_samples > 0 {
        warnings.push(format!(
            "{} covered texels have no sample: their weights are zero (black in the maps)",
            c.texels_without_samples
        ));
    }
    if c.texels_projection_fallback > 0 {
        warnings.push(format!(
            "{} texels had 1–2 samples and took their neighbours' weights",
            c.texels_projection_fallback
        ));
    }
    if c.bad_pixels > 0 {
        warnings.push(format!(
            "{} bad pixels (NaN, infinite or negative) were left out",
            c.bad_pixels
        ));
    }
    for (i, cl) in r.clusters.iter().enumerate() {
        if cl.texels < 20 {
            warnings.push(format!(
                "basis BRDF {i} is shaped by only {} texels",
                cl.texels
            ));
        }
    }
    if let Some(list) = report.get("warnings").and_then(|w| w.as_array()) {
        warnings.extend(
            list.iter()
                .map(|w| w.as_str().map_or(w.to_string(), str::to_string)),
        );
    }
    html += "<h2>Warnings</h2>";
    if warnings.is_empty() {
        html += "<p>none</p>";
    } else {
        html += "<ul>";
        for w in &warnings {
            let _ = write!(html, "<li class=warn>{}</li>", esc(w));
        }
        html += "</ul>";
    }
    // Seconds
    let s = &r.seconds;
    html += "<h2>Seconds per stage</h2><table><tr>";
    for name in [
        "load",
        "atlas",
        "visibility + resampling",
        "clustering",
        "projection",
        "normal fit",
        "export (before this page)",
    ] {
        let _ = write!(html, "<th>{name}</th>");
    }
    html += "</tr><tr>";
    for v in [
        s.load,
        s.atlas,
        s.visibility_and_resampling,
        s.clustering,
        s.projection,
        s.normal_fit,
        s.export,
    ] {
        let _ = write!(html, "<td>{v:.2}</td>");
    }
    html += "</tr></table>";
    // Clusters
    html += "<h2>Basis BRDFs</h2><p>Polar plots: the lobe in the plane of incidence, <i>f</i><sub>r</sub>·cos θ<sub>o</sub> (luminance) for light at 0° (blue), 30° (red), 60° (green) from the normal; the light comes from the left.</p>\
<table><tr><th>basis</th><th>colour</th><th class=l>ρ<sub>d</sub> (R, G, B)</th><th class=l>lobes (C<sub>xy</sub>, C<sub>z</sub>, n per channel)</th><th>texels</th><th>error</th><th>LM stop (R/G/B)</th><th>lobe</th></tr>";
    let palette = cluster_palette();
    for (i, (m, cl)) in outcome.materials.iter().zip(&r.clusters).enumerate() {
        let p = palette[i % palette.len()];
        let lobes: String = m
            .lobes
            .iter()
            .map(|l| {
                format!(
                    "C<sub>xy</sub> [{:.3}, {:.3}, {:.3}], C<sub>z</sub> [{:.3}, {:.3}, {:.3}], n [{:.1}, {:.1}, {:.1}]<br>",
                    l.cxy[0], l.cxy[1], l.cxy[2], l.cz[0], l.cz[1], l.cz[2], l.n[0], l.n[1], l.n[2]
                )
            })
            .chain(m.ggx.iter().map(|l| {
                format!(
                    "GGX f<sub>0</sub> [{:.3}, {:.3}, {:.3}], α [{:.3}, {:.3}, {:.3}]<br>",
                    l.f0[0], l.f0[1], l.f0[2], l.alpha[0], l.alpha[1], l.alpha[2]
                )
            }))
            .collect();
        let stops: Vec<String> = cl.lm.iter().map(|s| format!("{:?}", s.stop)).collect();
        let _ = write!(
            html,
            "<tr><td>{i}</td><td><span class=sw style=\"background:rgb({},{},{})\"></span></td><td class=l>{:.3}, {:.3}, {:.3}</td><td class=l>{lobes}</td><td>{}</td><td>{:.3e}</td><td class=l style=\"font-size:11px\">{}</td><td>{}</td></tr>",
            p[0],
            p[1],
            p[2],
            m.rho_d[0],
            m.rho_d[1],
            m.rho_d[2],
            cl.texels,
            cl.error,
            stops.join("<br>"),
            polar_plot(m)
        );
    }
    html += "</table>";
    if !r.cluster_counts_tried.is_empty() {
        html += "<p>Cluster counts tried:</p><table><tr><th>clusters</th><th>total error</th><th>projected error</th><th>kept</th></tr>";
        for t in &r.cluster_counts_tried {
            let _ = write!(
                html,
                "<tr><td>{}</td><td>{:.4e}</td><td>{:.4e}</td><td>{}</td></tr>",
                t.clusters,
                t.total_error,
                t.projected_error,
                if t.kept { "yes" } else { "no" }
            );
        }
        html += "</table>";
    }
    // Maps
    html += "<h2>Maps over the texture atlas</h2><div class=maps>";
    for (title, img, legend) in atlas_maps(prepared, outcome) {
        let _ = write!(
            html,
            "<div class=map><b>{}</b><br><img src=\"{}\" alt=\"{}\"><br>{legend}</div>",
            esc(title),
            data_uri(&img, &path)?,
            esc(title)
        );
    }
    html += "</div>";
    // Photographs beside re-renderings
    html += "<h2>Photographs, re-renderings and their difference</h2><p>Each row: the photograph, the fit rendered with the same camera and light (direct light, 4 samples per pixel), and |render − photo| per pixel (luminance) relative to the photograph's 99th-percentile luminance. Same exposure for photograph and render.</p><div class=views>";
    for row in rerenderings {
        html += row;
    }
    html += "</div><h2>Options</h2><pre>";
    html += &esc(&serde_json::to_string_pretty(&report.get("options")).unwrap_or_default());
    html += "</pre></body></html>\n";
    crate::io::atomic::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}
