//! `btfgpu render`: a `.btf` at a view and light (or a contact sheet), a capture image, or
//! a Ward fit folder.

use anyhow::{bail, Context, Result};

use super::commands::check_output;
use super::*;
use btfgpu::capture::Capture;
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::image::{write_rgb, Image};

/// `render FIT`: a Ward fit folder (`fit-ward`) at any view and light, exactly (the model
/// is analytic: no stored directions to snap to), or as a contact sheet.
fn render_ward(a: &RenderArgs) -> Result<()> {
    if a.image.is_some() {
        bail!(
            "{} is a Ward fit folder, not a capture: --image does not apply (give --view and --light)",
            a.input.display()
        );
    }
    let fit = btfgpu::fit::WardFit::load(&a.input)?;
    if let Some(sheet) = a.sheet {
        let what = format!("sheet of the {} fit", fit.model);
        return write_sheet(a, sheet, (fit.width, fit.height), &what, |pairs| {
            Ok((
                pairs.iter().map(|&(v, l)| fit.render(v, l)).collect(),
                String::new(),
            ))
        });
    }
    let (Some(view), Some(light)) = (a.view, a.light) else {
        bail!("rendering a Ward fit needs --view THETA,PHI and --light THETA,PHI (or --sheet VIEWSxLIGHTS)");
    };
    write_rgb(&a.out, &fit.render(view, light), a.exposure)?;
    let (vt, vp) = view.to_degrees();
    let (lt, lp) = light.to_degrees();
    eprintln!(
        "{} fit at view ({vt:.2}, {vp:.2}), light ({lt:.2}, {lp:.2}) -> {}",
        fit.model,
        a.out.display()
    );
    Ok(())
}

/// Writes `render --sheet VIEWSxLIGHTS` of an input of `size` texels: rows view zenith 0
/// to 75 degrees at `--view`'s azimuth (default 0), columns light azimuths around the
/// circle at `--light`'s zenith (default 45), each image from `images` (one per pair, in
/// [`btfgpu::render::sheet_pairs`] order, with a note for the message), then says what it
/// wrote.
fn write_sheet(
    a: &RenderArgs,
    (nv, nl): (usize, usize),
    (width, height): (usize, usize),
    what: &str,
    images: impl FnOnce(&[(Direction, Direction)]) -> Result<(Vec<Image>, String)>,
) -> Result<()> {
    check_sheet(nv, nl, width, height)?;
    let view_phi = a.view.map_or(0.0, |d| d.to_degrees().1);
    let light_theta = a.light.map_or(45.0, |d| d.to_degrees().0);
    let pairs = btfgpu::render::sheet_pairs(nv, nl, view_phi, light_theta);
    let (images, note) = images(&pairs)?;
    let gap = (width.max(height) / 16).max(1);
    write_rgb(
        &a.out,
        &btfgpu::formats::image::grid(&images, nl, gap),
        a.exposure,
    )?;
    eprintln!(
        "{nv} x {nl} {what}: rows view zenith 0 to 75 degrees at azimuth {view_phi:.1}, columns light azimuth 0 to {:.1} at zenith {light_theta:.1}{note} -> {}",
        360.0 * (nl - 1) as f64 / nl as f64,
        a.out.display()
    );
    Ok(())
}

/// Refuses a contact sheet of `nv x nl` images of `w x h` texels larger than
/// [`btfgpu::limits::MAX_FIGURE_PIXELS`], before anything is decoded.
fn check_sheet(nv: usize, nl: usize, w: usize, h: usize) -> Result<()> {
    let gap = (w.max(h) / 16).max(1) as u64;
    let (w, h) = (w as u64, h as u64);
    let (sw, sh) = (nl as u64 * (w + gap), nv as u64 * (h + gap));
    let max = btfgpu::limits::MAX_FIGURE_PIXELS;
    if sw.saturating_mul(sh) > max {
        bail!(
            "--sheet {nv}x{nl} of {w} x {h} images makes a {sw} x {sh} image ({} pixels), more than the {max} a figure may have; give fewer views or lights",
            sw.saturating_mul(sh)
        );
    }
    Ok(())
}

pub(super) fn render_cmd(a: &RenderArgs) -> Result<()> {
    btfgpu::formats::image::OutputKind::of(&a.out)?;
    if std::fs::metadata(&a.input).is_err() {
        bail!(
            "{}: no such file or folder (render takes a .btf, a capture folder or a Ward fit folder)",
            a.input.display()
        );
    }
    check_output(&a.out, &[&a.input])?;
    if a.input.is_dir() && a.input.join(btfgpu::fit::file::DESCRIPTION).is_file() {
        return render_ward(a);
    }
    if a.input.is_dir() {
        let Some(i) = a.image else {
            bail!("{} is a capture folder: give --image N", a.input.display());
        };
        let cap = Capture::open(&a.input)?;
        if i >= cap.len() {
            bail!(
                "--image {i}: {} has {} images (0 to {})",
                a.input.display(),
                cap.len(),
                cap.len() - 1
            );
        }
        let ci = cap.load(i)?;
        let rgb = btfgpu::formats::image::to_rgb(&ci.image);
        write_rgb(&a.out, &rgb, a.exposure)?;
        let (vt, vp) = ci.entry.view.to_degrees();
        let (lt, lp) = ci.entry.light.to_degrees();
        eprintln!(
            "image {i} ({}, view {vt:.2},{vp:.2}, light {lt:.2},{lp:.2}) -> {}",
            ci.entry.file,
            a.out.display()
        );
        return Ok(());
    }
    let rule = if a.interpolate {
        btfgpu::directions::SamplingRule::Interpolated
    } else {
        btfgpu::directions::SamplingRule::Nearest
    };
    if let Some(sheet) = a.sheet {
        let btf = FactorizedBtf::read(&a.input)?;
        let sampling = if a.interpolate {
            "interpolated"
        } else {
            "nearest stored directions"
        };
        return write_sheet(a, sheet, (btf.width, btf.height), "sheet", |pairs| {
            let (images, on) = btfgpu::render::decode_many(&btf, pairs, rule, a.backend)
                .with_context(|| format!("decoding {}", a.input.display()))?;
            Ok((images, format!(", {sampling}, decoded on {on}")))
        });
    }
    let (Some(view), Some(light)) = (a.view, a.light) else {
        bail!("rendering a .btf needs --view THETA,PHI and --light THETA,PHI (or --sheet VIEWSxLIGHTS)");
    };
    let btf = FactorizedBtf::read(&a.input)?;
    let (image, on): (Image, String) =
        btfgpu::render::decode_rgb_on(&btf, view, light, rule, a.backend)
            .with_context(|| format!("decoding {}", a.input.display()))?;
    write_rgb(&a.out, &image, a.exposure)?;
    if a.interpolate {
        let (vt, vp) = view.to_degrees();
        let (lt, lp) = light.to_degrees();
        eprintln!(
            "view ({vt:.2}, {vp:.2}), light ({lt:.2}, {lp:.2}), interpolated between the stored directions, decoded on {on} -> {}",
            a.out.display()
        );
    } else {
        let (v, l) = btfgpu::formats::decode::nearest_pair(&btf, view, light);
        let (vt, vp) = btf.views.get(v).to_degrees();
        let (lt, lp) = btf.lights.get(l).to_degrees();
        eprintln!(
            "view {v} ({vt:.2}, {vp:.2}), light {l} ({lt:.2}, {lp:.2}), decoded on {on} -> {}",
            a.out.display()
        );
    }
    Ok(())
}
