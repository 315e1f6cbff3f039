//! The provenance sidecar written beside a reconstruction (`OUT.btf.json`) and
//! [`reconstruct_files`], the file-to-file run that writes it with the `.btf`.

use super::*;

/// The provenance sidecar written beside a reconstruction (`OUT.btf.json`): everything
/// the DFMF header's 80-byte text fields are too short for.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Provenance {
    /// `btfgpu-provenance`.
    pub format: &'static str,
    /// Sidecar version.
    pub version: u32,
    /// The btfgpu version that wrote it.
    pub btfgpu: &'static str,
    /// The `.btf` it describes.
    pub output: String,
    /// The basis.
    pub basis: BasisProvenance,
    /// The capture.
    pub capture: CaptureProvenance,
    /// The weights.
    pub lambda: LambdaProvenance,
    /// The sample mapping.
    pub sampling: SamplingProvenance,
    /// What ran.
    pub backend: String,
    /// Stored scalar size in bytes.
    pub scalar_size: u8,
    /// Texels solved on their own (Y, U, V): partial and empty counts.
    pub flagged: [[usize; 2]; 3],
    /// The tile this file holds (`reconstruct --tile`), `null` for a whole capture.
    pub tile: Option<TileProvenance>,
    /// Seconds per stage (as `reconstruct -v` prints them).
    pub stages: Vec<(String, f64)>,
    /// Warnings printed.
    pub warnings: Vec<String>,
    /// Seconds, end to end.
    pub seconds: f64,
}

/// The basis of a [`Provenance`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct BasisProvenance {
    /// Path as given.
    pub path: String,
    /// SHA-256 of the file, hex.
    pub sha256: String,
    /// Training materials.
    pub materials: Vec<String>,
    /// Rank per channel.
    pub ranks: [usize; 3],
}

/// The capture of a [`Provenance`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct CaptureProvenance {
    /// Path as given.
    pub path: String,
    /// Images.
    pub images: usize,
    /// Texels.
    pub width: usize,
    /// Texels.
    pub height: usize,
    /// [`Capture::digest`]: tiles of one capture share it, and `merge` checks it.
    pub digest: String,
}

/// The weights of a [`Provenance`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct LambdaProvenance {
    /// `given` or `auto`.
    pub mode: &'static str,
    /// LY.
    pub luminance: f64,
    /// LC.
    pub color: f64,
    /// The cross-validation curves, when chosen automatically.
    pub choice: Option<LambdaChoice>,
}

/// The sampling of a [`Provenance`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct SamplingProvenance {
    /// `nearest` (each image at its nearest basis view and light), `interpolated` or
    /// `idw-K` (a weighted combination of neighbouring basis rows).
    pub method: String,
    /// Y samples.
    pub y_samples: usize,
    /// U (and V) samples.
    pub color_samples: usize,
    /// Largest mapping distance, degrees.
    pub max_mapping_degrees: f64,
    /// How the samples were weighted ([`crate::solve::Weighting::name`]).
    pub weights: String,
    /// What the fit shrank toward ([`crate::solve::Prior::name`]).
    pub prior: String,
    /// The tap anchors' weight ([`Options::anchor`]; 0: none).
    pub anchor: f64,
    /// The free-normal carrier mixed in toward the normal ([`Options::normal_blend`]), when
    /// the reconstruction mixed one in (the carrier prior with a lobe-refined carrier's
    /// residual basis and a share above 0); `null` otherwise.
    pub free_normals: Option<FreeNormalsProvenance>,
}

/// The free normals' mix of a carrier reconstruction ([`crate::residual::NormalBlend`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct FreeNormalsProvenance {
    /// The free-normal carrier's share toward the normal.
    pub share: f64,
    /// View zenith, degrees, where the share starts to fall and where it is gone.
    pub ramp_degrees: [f64; 2],
    /// Where the free-normal refinement started ([`crate::residual::FreeStart::name`]).
    pub start: String,
}

/// The sidecar's path for an output: `OUT.btf` -> `OUT.btf.json`.
pub fn sidecar_path(out: &std::path::Path) -> std::path::PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".json");
    std::path::PathBuf::from(s)
}

/// The whole `reconstruct` command: refuses unsafe outputs (the `.btf` and its sidecar),
/// loads the basis and the capture, reconstructs into `out`, and writes the provenance
/// sidecar `OUT.btf.json` beside it.
pub fn reconstruct_files(
    basis_path: &std::path::Path,
    capture_path: &std::path::Path,
    out: &std::path::Path,
    options: &Options,
    progress: &mut dyn FnMut(usize),
) -> Result<(StreamedReconstruction, Provenance), ReconstructError> {
    use crate::inputs::check_not_input;
    use crate::output::check_target;
    let start = std::time::Instant::now();
    let sidecar = sidecar_path(out);
    for o in [out, sidecar.as_path()] {
        check_target(o)?;
        check_not_input(o, &[basis_path, capture_path])?;
    }
    let setting = options.lambda;
    let t = std::time::Instant::now();
    // The basis is read once: hashed and parsed from the same bytes.
    let digest = crate::cache::FileDigest::before_read(basis_path);
    let bytes = std::fs::read(basis_path).map_err(|source| crate::basis::BasisError::Io {
        path: basis_path.display().to_string(),
        source,
    })?;
    let read_s = t.elapsed().as_secs_f64();
    // The hash (software SHA-256, ~0.5 GB/s, or the digest cache's) runs beside the
    // parse and the solve.
    // The capture's digest (its manifest and every image file) too.
    let (sha256, basis, capture, rec) = std::thread::scope(|scope| {
        let hash = scope.spawn(|| digest.sha256(basis_path, &bytes));
        let mut run = || -> Result<_, ReconstructError> {
            let t = std::time::Instant::now();
            let basis = Basis::from_bytes(&bytes, &basis_path.display().to_string())?;
            let capture = Capture::open(capture_path)?;
            let open_s = t.elapsed().as_secs_f64();
            let capture_hash = scope.spawn({
                let capture = capture.clone();
                move || capture.digest()
            });
            let rec = reconstruct_capture_to_file(&basis, &capture, options, out, progress);
            let capture_digest = capture_hash
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p));
            let mut rec = rec?;
            rec.seconds.insert(0, ("open".into(), read_s + open_s));
            Ok((basis, (capture, capture_digest?), rec))
        };
        let done = run();
        let sha256 = hash.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
        done.map(|(b, c, r)| (sha256, b, c, r))
    })?;
    let (capture, capture_digest) = capture;
    let mut tile = rec.tile.clone();
    if let Some(t) = tile.as_mut() {
        // The tile's own hash, for `merge` to tie the file to this sidecar.
        let bytes = std::fs::read(out).map_err(|e| crate::output::OutputError::Io {
            path: out.display().to_string(),
            message: crate::output::io_message(&e),
        })?;
        t.sha256 = crate::cache::sha256_hex(&bytes);
    }
    let m = &capture.manifest;
    let prov = Provenance {
        format: "btfgpu-provenance",
        version: 1,
        btfgpu: env!("CARGO_PKG_VERSION"),
        output: out.display().to_string(),
        basis: BasisProvenance {
            path: basis_path.display().to_string(),
            sha256,
            materials: basis.materials.clone(),
            ranks: [0, 1, 2].map(|c| basis.channels[c].rank()),
        },
        capture: CaptureProvenance {
            path: capture_path.display().to_string(),
            images: m.images.len(),
            width: m.width,
            height: m.height,
            digest: capture_digest,
        },
        lambda: LambdaProvenance {
            mode: match setting {
                LambdaSetting::Given(_) => "given",
                LambdaSetting::Auto(_) => "auto",
            },
            luminance: rec.lambda.luminance,
            color: rec.lambda.color,
            choice: rec.lambda_choice.clone(),
        },
        sampling: SamplingProvenance {
            method: rec.sampling.rule.name(),
            y_samples: rec.sampling.len(0),
            color_samples: rec.sampling.len(1),
            max_mapping_degrees: rec.sampling.max_distance_deg,
            weights: rec.sampling.weighting.name().to_string(),
            prior: rec.sampling.prior.name().to_string(),
            anchor: rec.sampling.anchor,
            free_normals: {
                let b = options.normal_blend;
                let lobe = basis
                    .residual
                    .as_ref()
                    .is_some_and(|r| r.carrier == crate::residual::WARD_LOBE);
                (rec.sampling.prior == crate::solve::Prior::Carrier && lobe && b.weight > 0.0)
                    .then_some(FreeNormalsProvenance {
                        share: b.weight,
                        ramp_degrees: b.ramp,
                        start: b.start.name(),
                    })
            },
        },
        backend: rec.backend.clone(),
        scalar_size: options.scalar.size(),
        flagged: rec.flagged.map(|f| [f.partial, f.empty]),
        tile,
        stages: rec.seconds.clone(),
        warnings: rec.warnings.clone(),
        seconds: start.elapsed().as_secs_f64(),
    };
    crate::output::write_json(&sidecar, &prov)?;
    Ok((rec, prov))
}
