//! Where outputs go, and the rules that keep them from destroying anything.
//!
//! Every file and folder btfgpu writes goes through this module:
//!
//! - [`check_target`] refuses an output that exists and is not a regular file (a device
//!   node, FIFO, symlink or folder is never replaced), and [`crate::inputs::check_not_input`] refuses an
//!   output that is one of the command's inputs or lies inside an input folder.
//! - `PartialFile` and [`PartialDir`] are the temporary beside the target
//!   (`.btfgpu-partial-*`), renamed into place only when complete. They are registered
//!   while they live, so an interrupt handler can remove them (`remove_partials`); on an
//!   error they are removed by their destructors.
//! - A replaced file keeps its mode; a new one gets the mode the umask gives (the
//!   temporary is created with `0o666` and the process umask applied).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use thiserror::Error;

/// The prefix of every temporary output.
pub(crate) const PARTIAL_PREFIX: &str = ".btfgpu-partial-";

/// Why an output cannot be written.
#[derive(Debug, Error)]
pub enum OutputError {
    /// The target exists and is not a regular file.
    #[error("{path}: exists and is {what}, not a regular file; refusing to replace it")]
    NotRegular { path: String, what: &'static str },
    /// A folder output's target exists and is not a folder.
    #[error("{path}: exists and is {what}, not a folder; refusing to replace it")]
    NotFolder { path: String, what: &'static str },
    /// The target is one of the inputs, or inside an input folder.
    #[error("{path}: the output would overwrite the input {input}; choose another output path")]
    IsInput { path: String, input: String },
    /// The target lies inside an input folder.
    #[error("{path}: lies inside the input folder {input}; write outputs outside it (an input folder is never written to)")]
    InsideInput { path: String, input: String },
    /// A folder output exists and is not empty.
    #[error("{path}: exists and is not an empty folder; refusing to write into it")]
    NotEmpty { path: String },
    /// Creating, writing or renaming failed.
    #[error("{path}: {message}")]
    Io { path: String, message: String },
}

impl OutputError {
    fn io(path: &Path, e: &std::io::Error) -> Self {
        OutputError::Io {
            path: path.display().to_string(),
            message: io_message(e),
        }
    }
}

/// An I/O error's text without the "(os error N)" suffix the path already makes
/// redundant.
pub(crate) fn io_message(e: &std::io::Error) -> String {
    let s = e.to_string();
    match s.find(" (os error") {
        Some(i) => s[..i].to_string(),
        None => s,
    }
}

pub(crate) fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    let t = meta.file_type();
    if t.is_symlink() {
        return "a symbolic link";
    }
    if t.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_file() {
        return "a regular file";
    }
    "an unknown kind of file"
}

/// Refuses a file output that exists and is not a regular file.
pub fn check_target(path: &Path) -> Result<(), OutputError> {
    match std::fs::symlink_metadata(path) {
        Ok(meta) if !meta.file_type().is_file() => Err(OutputError::NotRegular {
            path: path.display().to_string(),
            what: kind_of(&meta),
        }),
        _ => Ok(()),
    }
}

/// The absolute, symlink-free form of a path that may not exist yet: its parent is
/// resolved and the file name appended.
pub(crate) fn resolve(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let base = parent
        .canonicalize()
        .unwrap_or_else(|_| parent.to_path_buf());
    match path.file_name() {
        Some(n) => base.join(n),
        None => base,
    }
}

/// Makes sure `dir` is a folder a command may keep its work in (a benchmark's `--work`):
/// created when missing, an error naming it when it exists and is not a folder.
pub fn work_folder(dir: &Path) -> Result<(), OutputError> {
    if let Ok(meta) = std::fs::metadata(dir) {
        if !meta.is_dir() {
            return Err(OutputError::NotFolder {
                path: dir.display().to_string(),
                what: kind_of(&meta),
            });
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| OutputError::io(dir, &e))
}

/// The first path of `paths` that names the same file as an earlier one (through another
/// spelling or a link) or a copy of it (the same length and bytes): `(earlier, later)`
/// indices. Files of one length are compared piece by piece and stop at the first
/// difference, which for two materials comes within the first piece.
pub fn first_duplicate<P: AsRef<Path>>(paths: &[P]) -> Option<(usize, usize)> {
    let resolved: Vec<PathBuf> = paths.iter().map(|p| resolve(p.as_ref())).collect();
    let len: Vec<Option<u64>> = resolved
        .iter()
        .map(|p| {
            std::fs::metadata(p)
                .ok()
                .filter(|m| m.is_file())
                .map(|m| m.len())
        })
        .collect();
    (0..resolved.len()).find_map(|j| {
        (0..j)
            .find(|&i| {
                resolved[i] == resolved[j]
                    || (len[i].is_some()
                        && len[i] == len[j]
                        && same_bytes(&resolved[i], &resolved[j]))
            })
            .map(|i| (i, j))
    })
}

/// Whether two files hold the same bytes (false when either cannot be read).
fn same_bytes(a: &Path, b: &Path) -> bool {
    use std::io::Read;
    let (Ok(mut fa), Ok(mut fb)) = (std::fs::File::open(a), std::fs::File::open(b)) else {
        return false;
    };
    let (mut ba, mut bb) = (vec![0u8; 1 << 16], vec![0u8; 1 << 16]);
    loop {
        let Ok(n) = fa.read(&mut ba) else {
            return false;
        };
        if n == 0 {
            return fb.read(&mut bb[..1]).is_ok_and(|m| m == 0);
        }
        if fb.read_exact(&mut bb[..n]).is_err() || ba[..n] != bb[..n] {
            return false;
        }
    }
}

static PARTIALS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

pub(crate) fn register(path: &Path) {
    if let Ok(mut v) = PARTIALS.lock() {
        v.push(path.to_path_buf());
    }
}

pub(crate) fn unregister(path: &Path) {
    if let Ok(mut v) = PARTIALS.lock() {
        v.retain(|p| p != path);
    }
}

fn remove_all(list: &[PathBuf]) -> usize {
    let mut n = 0;
    for p in list {
        // A folder is first renamed away, so a thread still writing into it fails on its
        // next file instead of refilling it while it is removed (an interrupt during a
        // capture of 20,000 images took up to 32 s of retries); then removed once.
        let doomed = p.with_file_name(format!(
            "{}-removing",
            p.file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        ));
        let p = if p.is_dir() && std::fs::rename(p, &doomed).is_ok() {
            &doomed
        } else {
            p
        };
        // Another thread may still be writing into a folder: retry until it is gone.
        let mut ok = false;
        for _ in 0..20 {
            let r = if p.is_dir() {
                std::fs::remove_dir_all(p)
            } else {
                std::fs::remove_file(p)
            };
            match r {
                Ok(()) => ok = true,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(_) => {
                    std::thread::sleep(std::time::Duration::from_millis(5));
                    continue;
                }
            }
            break;
        }
        n += ok as usize;
    }
    n
}

/// For an interrupt handler: removes every temporary output in progress and exits with
/// `code`, holding the registry's lock throughout, so no thread can start a new temporary
/// (it blocks registering it) between the cleanup and the exit.
pub fn remove_partials_and_exit(code: i32) -> ! {
    let guard = PARTIALS.lock();
    if let Ok(list) = &guard {
        remove_all(list);
    }
    eprintln!("btfgpu: interrupted; partial outputs removed");
    std::process::exit(code)
}

fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A temporary file beside its target, renamed over the target by [`PartialFile::commit`]
/// and removed when dropped uncommitted.
pub(crate) struct PartialFile {
    /// `None` once committed.
    file: Option<tempfile::NamedTempFile>,
    target: PathBuf,
}

impl PartialFile {
    /// Creates the temporary for `target`, after [`check_target`].
    pub fn create(target: &Path) -> Result<Self, OutputError> {
        check_target(target)?;
        let mut b = tempfile::Builder::new();
        b.prefix(PARTIAL_PREFIX);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            // 0o666 minus the umask, as a plain `File::create` would get.
            b.permissions(std::fs::Permissions::from_mode(0o666));
        }
        let file = b
            .tempfile_in(parent_of(target))
            .map_err(|e| OutputError::io(target, &e))?;
        register(file.path());
        Ok(Self {
            file: Some(file),
            target: target.to_path_buf(),
        })
    }

    /// The open temporary file.
    pub(crate) fn file_mut(&mut self) -> &mut std::fs::File {
        self.file
            .as_mut()
            .expect("live until committed")
            .as_file_mut()
    }

    /// The target path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Syncs the temporary and renames it over the target, keeping the mode of a file it
    /// replaces.
    pub fn commit(mut self) -> Result<(), OutputError> {
        let target = self.target.clone();
        let err = |e: &std::io::Error| OutputError::io(&target, e);
        check_target(&target)?;
        let file = self.file.take().expect("live until committed");
        let tmp = file.path().to_path_buf();
        unregister(&tmp);
        if let Ok(meta) = std::fs::metadata(&target) {
            file.as_file()
                .set_permissions(meta.permissions())
                .map_err(|e| err(&e))?;
        }
        file.as_file().sync_all().map_err(|e| err(&e))?;
        file.persist(&target).map_err(|e| err(&e.error))?;
        Ok(())
    }
}

impl Drop for PartialFile {
    fn drop(&mut self) {
        if let Some(f) = &self.file {
            unregister(f.path());
        }
    }
}

/// Writes a file through `f` into a `PartialFile`, then commits it. On error the
/// temporary is removed and the target is untouched.
pub fn write_atomically<E>(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<&mut std::fs::File>) -> Result<(), E>,
) -> Result<(), E>
where
    E: From<OutputError>,
{
    let mut partial = PartialFile::create(path)?;
    {
        let mut w = BufWriter::with_capacity(1 << 20, partial.file_mut());
        f(&mut w)?;
        w.flush().map_err(|e| OutputError::io(path, &e))?;
    }
    partial.commit()?;
    Ok(())
}

/// Writes `text` to `path` atomically ([`write_atomically`]).
pub fn write_text_atomically(path: &Path, text: &str) -> Result<(), OutputError> {
    write_atomically(path, |w| {
        w.write_all(text.as_bytes())
            .map_err(|e| OutputError::io(path, &e))
    })
}

/// Writes `value` as pretty-printed JSON to `path` atomically
/// ([`write_atomically`]). The project's JSON types always serialise (no maps with
/// non-string keys), so a serialisation failure is reported as an I/O-style error on the
/// file rather than a panic.
pub fn write_json<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), OutputError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| OutputError::Io {
        path: path.display().to_string(),
        message: format!("cannot be written as JSON: {e}"),
    })?;
    write_text_atomically(path, &text)
}

/// A temporary folder beside its target folder, renamed into place by
/// [`PartialDir::commit`] and removed when dropped uncommitted.
pub struct PartialDir {
    dir: Option<tempfile::TempDir>,
    target: PathBuf,
}

impl PartialDir {
    /// Creates the temporary for `target`, which must not exist or be an empty folder.
    pub fn create(target: &Path) -> Result<Self, OutputError> {
        match std::fs::symlink_metadata(target) {
            Ok(meta) if meta.file_type().is_dir() => {
                let empty = std::fs::read_dir(target)
                    .map_err(|e| OutputError::io(target, &e))?
                    .next()
                    .is_none();
                if !empty {
                    return Err(OutputError::NotEmpty {
                        path: target.display().to_string(),
                    });
                }
            }
            Ok(meta) => {
                return Err(OutputError::NotFolder {
                    path: target.display().to_string(),
                    what: kind_of(&meta),
                })
            }
            Err(_) => {}
        }
        let parent = parent_of(target);
        std::fs::create_dir_all(parent).map_err(|e| OutputError::io(parent, &e))?;
        let dir = tempfile::Builder::new()
            .prefix(PARTIAL_PREFIX)
            .tempdir_in(parent)
            .map_err(|e| OutputError::io(target, &e))?;
        register(dir.path());
        Ok(Self {
            dir: Some(dir),
            target: target.to_path_buf(),
        })
    }

    /// The temporary folder to write into.
    pub fn path(&self) -> &Path {
        self.dir.as_ref().expect("live until committed").path()
    }

    /// The target folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Renames the temporary folder to the target (an empty target folder is replaced).
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        let dir = self.dir.take().expect("live until committed");
        let tmp = dir.keep();
        unregister(&tmp);
        if self.target.is_dir() {
            // Only an empty folder gets here (checked at creation).
            let _ = std::fs::remove_dir(&self.target);
        }
        if let Err(e) = std::fs::rename(&tmp, &self.target) {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(OutputError::io(&self.target, &e));
        }
        Ok(self.target.clone())
    }
}

impl Drop for PartialDir {
    fn drop(&mut self) {
        if let Some(d) = &self.dir {
            unregister(d.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_output_over_a_file_names_what_it_is() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("out");
        std::fs::write(&file, b"x").unwrap();
        let e = PartialDir::create(&file)
            .err()
            .expect("a file is not a folder");
        assert_eq!(
            e.to_string(),
            format!(
                "{}: exists and is a regular file, not a folder; refusing to replace it",
                file.display()
            )
        );
        assert_eq!(std::fs::read(&file).unwrap(), b"x");
    }

    #[test]
    fn io_message_drops_the_os_error_suffix() {
        let e = std::io::Error::from_raw_os_error(2);
        assert!(!io_message(&e).contains("os error"));
    }

    #[test]
    fn replaced_file_keeps_its_mode_and_a_failed_write_leaves_nothing() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("out.bin");
        std::fs::write(&p, b"old").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        write_atomically::<OutputError>(&p, |w| {
            w.write_all(b"new").unwrap();
            Ok(())
        })
        .unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o640);
        let r = write_atomically::<OutputError>(&p, |_| {
            Err(OutputError::NotEmpty {
                path: "forced".into(),
            })
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }
}
