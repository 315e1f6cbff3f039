//! Reading back what a reconstruction recorded in its provenance sidecar (`OUT.btf.json`,
//! written by [`super::reconstruct_files`]): the automatic lambda's curve, which
//! `compare` and `--lambda-plot` draw. Read here, beside the writer, so the figures take
//! plain [`LambdaChoice`] data.

use std::path::Path;

use super::ReconstructError;
use crate::solve::LambdaChoice;

/// The automatic lambda's curve recorded in a reconstruction's provenance sidecar
/// (`OUT.btf.json`): `Ok(Ok(choice))`, or `Ok(Err(reason))` when there is none (no
/// sidecar, a given lambda); an unreadable or malformed sidecar is an error.
pub fn sidecar_curve(btf: &Path) -> Result<Result<LambdaChoice, String>, ReconstructError> {
    let side = super::sidecar_path(btf);
    let bytes = match std::fs::read(&side) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok(Err(format!(
                "{} has no provenance sidecar {}",
                btf.display(),
                side.display()
            )))
        }
        Err(e) => {
            return Err(ReconstructError::Sidecar {
                path: side.display().to_string(),
                message: crate::output::io_message(&e),
            })
        }
    };
    curve_from_sidecar(&bytes, &side)
}

/// [`sidecar_curve`] on a sidecar's bytes (`side` names it): the recorded lambda choice,
/// `Ok(Err(why))` when lambda was given, an error for a damaged sidecar. The fuzzing and
/// mutation tests' entry point.
pub fn curve_from_sidecar(
    bytes: &[u8],
    side: &Path,
) -> Result<Result<LambdaChoice, String>, ReconstructError> {
    let bad = |message: String| ReconstructError::Sidecar {
        path: side.display().to_string(),
        message,
    };
    let v: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| bad(format!("not JSON: {e}")))?;
    if v["format"] != "btfgpu-provenance" {
        return Err(bad("not a btfgpu provenance sidecar".into()));
    }
    match &v["lambda"]["choice"] {
        serde_json::Value::Null => Ok(Err(format!(
            "{}: lambda was {}, not chosen automatically",
            side.display(),
            v["lambda"]["mode"].as_str().unwrap_or("given")
        ))),
        c => LambdaChoice::from_json(c).map(Ok).map_err(bad),
    }
}
