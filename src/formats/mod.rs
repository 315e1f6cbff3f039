//! File formats: the Bonn DFMF `.btf` container ([`dfmf`]) and the image files of
//! captures and renders ([`image`]: EXR in, EXR and PNG out).
//!
//! Every writer here goes through [`write_atomically`]: the bytes land in a temporary file
//! beside the target, which is renamed over it only once everything was written, so a
//! failed command never leaves half a file behind.

pub mod dfmf;
pub mod image;

use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes a file through `f` into a temporary file in the target's folder, then renames it
/// into place. On error the temporary file is removed and the target is untouched.
pub fn write_atomically<E>(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<&mut std::fs::File>) -> Result<(), E>,
) -> Result<(), E>
where
    E: From<std::io::Error>,
{
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".btfgpu-partial-")
        .tempfile_in(dir)?;
    {
        let mut w = BufWriter::with_capacity(1 << 20, tmp.as_file_mut());
        f(&mut w)?;
        w.flush()?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
