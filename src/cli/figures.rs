//! The commands that join a library job and its figures: `compare` (load the reference
//! and the candidates, read each candidate's lambda curve from its sidecar, draw
//! [`btfgpu::figure::compare`]) and `reconstruct`'s curve outputs (`--lambda-curve`,
//! `--lambda-plot`). The library's figures take plain data; the files, the output checks
//! and the order of work live here.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

use btfgpu::eval::Appearance;
use btfgpu::figure::{CompareOptions, CompareReport};
use btfgpu::solve::{LambdaChoice, LambdaSetting};

/// The candidates' display name: the file name.
fn display_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// The whole `compare` command: refuses an unsafe `out` (not `.png`, an input, not a
/// regular file) before reading anything, loads the reference (a `.btf` or a material
/// JSON) and the candidates (each a `.btf` or a Ward fit folder) with
/// [`btfgpu::eval::Subject::load`], takes the lambda curve of each candidate `.btf` that has
/// a provenance sidecar recording one (the report's notes say which have none), and draws
/// [`compare`].
pub(super) fn compare_files(
    reference: &Path,
    candidates: &[PathBuf],
    options: &CompareOptions,
    out: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CompareReport> {
    use btfgpu::eval::Subject;
    let sidecars: Vec<PathBuf> = candidates
        .iter()
        .map(|c| btfgpu::reconstruct::sidecar_path(c))
        .collect();
    let mut inputs: Vec<&Path> = vec![reference];
    inputs.extend(candidates.iter().map(|p| p.as_path()));
    inputs.extend(sidecars.iter().map(|p| p.as_path()));
    btfgpu::output::check_target(out)?;
    btfgpu::inputs::check_not_input(out, &inputs)?;
    if !out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        bail!("{}: the figure is a PNG; name it .png", out.display());
    }
    // The candidates first: a material reference of another size is refused before it is
    // built.
    let mut subjects = Vec::with_capacity(candidates.len());
    for c in candidates {
        let s = Subject::load(c)?;
        if matches!(s, Subject::Material(_)) {
            bail!(
                "{}: a material JSON is ground truth; give it as --reference (candidates are .btf files or Ward fit folders)",
                c.display()
            );
        }
        subjects.push(s);
    }
    let r = Subject::load_sized(reference, subjects.first().map(|s| s.appearance().size()))?;
    if matches!(r, Subject::Ward(_)) {
        bail!(
            "{}: a Ward fit cannot be the reference (give a .btf or a material JSON)",
            reference.display()
        );
    }
    let mut notes = Vec::new();
    let mut curves: Vec<(String, LambdaChoice)> = Vec::new();
    let names: Vec<String> = candidates.iter().map(|c| display_name(c)).collect();
    for ((path, s), name) in candidates.iter().zip(&subjects).zip(&names) {
        if let Subject::Btf(_) = s {
            match btfgpu::reconstruct::sidecar_curve(path)? {
                Ok(choice) => curves.push((name.clone(), choice)),
                Err(why) => notes.push(format!("no lambda-curve panel for {name}: {why}")),
            }
        }
    }
    let cands: Vec<(&str, &dyn Appearance)> = names
        .iter()
        .zip(&subjects)
        .map(|(n, s)| (n.as_str(), s.appearance()))
        .collect();
    let curve_refs: Vec<(&str, &LambdaChoice)> =
        curves.iter().map(|(n, c)| (n.as_str(), c)).collect();
    let mut opts = options.clone();
    if opts.reference_name == CompareOptions::default().reference_name {
        opts.reference_name = format!("{} ({})", display_name(reference), r.kind());
    }
    let mut report =
        btfgpu::figure::compare(r.appearance(), &cands, &opts, &curve_refs, out, progress)?;
    report.notes = notes;
    Ok(report)
}

/// The curve outputs of a reconstruction (`--lambda-curve`, `--lambda-plot`).
#[derive(Clone, Debug, Default)]
pub(super) struct CurveOutputs {
    /// The [`LambdaChoice`] as JSON.
    pub(super) json: Option<PathBuf>,
    /// Its plot ([`lambda_curve`]), PNG.
    pub(super) plot: Option<PathBuf>,
}

impl CurveOutputs {
    fn paths(&self) -> Vec<&Path> {
        self.json
            .iter()
            .chain(&self.plot)
            .map(|p| p.as_path())
            .collect()
    }

    /// Refuses the outputs before any work: with a given lambda (there is no curve), a
    /// plot not named `.png`, a target that is not a regular file, one of `inputs`, or one
    /// of `others` (the command's other outputs) or each other.
    pub(super) fn check(
        &self,
        setting: &LambdaSetting,
        inputs: &[&Path],
        others: &[&Path],
    ) -> Result<()> {
        let paths = self.paths();
        if paths.is_empty() {
            return Ok(());
        }
        if let LambdaSetting::Given(l) = setting {
            bail!(
                "{}: a lambda curve exists only for the automatic lambda (--lambda auto); lambda was given ({},{})",
                paths[0].display(),
                l.luminance,
                l.color
            );
        }
        if let Some(p) = &self.plot {
            if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                bail!("{}: the lambda plot is a PNG; name it .png", p.display());
            }
        }
        let mut all_inputs: Vec<&Path> = inputs.to_vec();
        all_inputs.extend(others);
        for (i, p) in paths.iter().enumerate() {
            btfgpu::output::check_target(p)?;
            btfgpu::inputs::check_not_input(p, &all_inputs)?;
            if paths[..i]
                .iter()
                .any(|q| btfgpu::inputs::check_not_input(p, &[q]).is_err())
            {
                bail!(
                    "{}: given as both the lambda curve and the lambda plot",
                    p.display()
                );
            }
        }
        Ok(())
    }

    /// Writes the outputs asked for (atomically). Returns the paths written.
    pub(super) fn write(&self, choice: &LambdaChoice) -> Result<Vec<PathBuf>> {
        let mut done = Vec::new();
        if let Some(p) = &self.json {
            btfgpu::output::write_json(p, choice)?;
            done.push(p.clone());
        }
        if let Some(p) = &self.plot {
            btfgpu::figure::lambda_curve(choice, p)?;
            done.push(p.clone());
        }
        Ok(done)
    }
}

/// [`btfgpu::reconstruct::reconstruct_files`] with the curve outputs: checks them with the
/// `.btf` and its sidecar before the work, reconstructs, then writes them. Returns the
/// reconstruction, its provenance and the curve files written.
pub(super) fn reconstruct_files_with_curves(
    basis: &Path,
    capture: &Path,
    out: &Path,
    options: &btfgpu::reconstruct::Options,
    curves: &CurveOutputs,
    progress: &mut dyn FnMut(usize),
) -> Result<(
    btfgpu::reconstruct::StreamedReconstruction,
    btfgpu::reconstruct::Provenance,
    Vec<PathBuf>,
)> {
    let sidecar = btfgpu::reconstruct::sidecar_path(out);
    curves.check(&options.lambda, &[basis, capture], &[out, &sidecar])?;
    let (rec, prov) =
        btfgpu::reconstruct::reconstruct_files(basis, capture, out, options, progress)?;
    let written = match &rec.lambda_choice {
        Some(choice) => curves.write(choice)?,
        None => Vec::new(),
    };
    Ok((rec, prov, written))
}
