//! The user's cache folder: tuned GPU kernels ([`crate::gpu::tune`]) and file digests.
//!
//! The folder is `$BTFGPU_CACHE_DIR`, else `$XDG_CACHE_HOME/btfgpu`, else
//! `~/.cache/btfgpu` (`%LOCALAPPDATA%\btfgpu` on Windows). Nothing in it is needed: a
//! missing, unreadable or unwritable cache only costs time, never a result.
//!
//! **Digests** (`digests.json`): the SHA-256 of a large input (a class basis is hundreds
//! of MB; hashing it costs a CPU-second per run) is stored under the file's identity: its
//! canonical path, size, modification time in nanoseconds and, on Unix, device and inode.
//! A file rewritten in any way that changes one of these is hashed again; this is the
//! same stat-based check `git` uses for its index and `make` for its targets.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The cache folder (see the module docs), if one can be named.
pub(crate) fn cache_dir() -> Option<PathBuf> {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    if let Some(d) = var("BTFGPU_CACHE_DIR") {
        return Some(d);
    }
    if cfg!(windows) {
        return var("LOCALAPPDATA").map(|d| d.join("btfgpu"));
    }
    var("XDG_CACHE_HOME")
        .map(|d| d.join("btfgpu"))
        .or_else(|| var("HOME").map(|h| h.join(".cache").join("btfgpu")))
}

const DIGESTS: &str = "digests.json";
const DIGESTS_FORMAT: &str = "btfgpu-digest-cache";
/// Entries kept (the most recently stored).
const MAX_DIGESTS: usize = 256;

#[derive(Debug, Default, Serialize, Deserialize)]
struct DigestFile {
    format: String,
    version: u32,
    /// Identity -> (hex SHA-256, store sequence number).
    entries: BTreeMap<String, (String, u64)>,
}

/// The identity a digest is stored under, `None` when the file cannot be stat'ed.
fn identity(path: &Path) -> Option<String> {
    let canonical = std::fs::canonicalize(path).ok()?;
    let meta = std::fs::metadata(&canonical).ok()?;
    let mtime = meta
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos();
    #[cfg(unix)]
    let node = {
        use std::os::unix::fs::MetadataExt;
        format!("{}:{}", meta.dev(), meta.ino())
    };
    #[cfg(not(unix))]
    let node = String::new();
    Some(format!(
        "{} size {} mtime {mtime} node {node}",
        canonical.display(),
        meta.len()
    ))
}

fn read_digests(dir: &Path) -> DigestFile {
    std::fs::read_to_string(dir.join(DIGESTS))
        .ok()
        .and_then(|t| serde_json::from_str::<DigestFile>(&t).ok())
        .filter(|d| d.format == DIGESTS_FORMAT && d.version == 1)
        .unwrap_or_default()
}

/// Hex SHA-256 of bytes.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A file's identity taken before it is read, to hash what was read with
/// [`FileDigest::sha256`]: the digest cache is used only when the identity is the same
/// before and after the read, so a file changed meanwhile is never stored under a wrong hash.
#[derive(Debug, Clone)]
pub(crate) struct FileDigest {
    dir: Option<PathBuf>,
    id: Option<String>,
}

/// Files modified this recently are not stored: on a file system with coarse timestamps a
/// rewrite within the same tick would keep the identity (git's "racy clean" entries).
const SETTLE: std::time::Duration = std::time::Duration::from_secs(2);

impl FileDigest {
    /// The identity of `path` now, with the digest cache in [`cache_dir`].
    pub(crate) fn before_read(path: &Path) -> Self {
        Self::in_dir(cache_dir(), path)
    }

    /// The same with the cache in `dir` (`None`: no cache).
    pub(crate) fn in_dir(dir: Option<PathBuf>, path: &Path) -> Self {
        let id = dir.as_ref().and_then(|_| identity(path));
        Self { dir, id }
    }

    /// The hex SHA-256 of `bytes`, the contents of `path` read after [`Self::before_read`]:
    /// from the digest cache when the identity is stored there, else computed and stored.
    /// Cache errors are ignored.
    pub fn sha256(&self, path: &Path, bytes: &[u8]) -> String {
        let (Some(dir), Some(id)) = (&self.dir, &self.id) else {
            return sha256_hex(bytes);
        };
        if identity(path).as_ref() != Some(id) {
            return sha256_hex(bytes);
        }
        if let Some((hex, _)) = read_digests(dir).entries.get(id) {
            return hex.clone();
        }
        let hex = sha256_hex(bytes);
        let settled = std::fs::metadata(path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|m| m.elapsed().ok())
            .is_some_and(|age| age >= SETTLE);
        if settled && identity(path).as_ref() == Some(id) {
            let _ = store_digest(dir, id.clone(), &hex);
        }
        hex
    }
}

fn store_digest(dir: &Path, id: String, hex: &str) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let mut file = read_digests(dir);
    file.format = DIGESTS_FORMAT.into();
    file.version = 1;
    let next = file.entries.values().map(|(_, n)| n + 1).max().unwrap_or(0);
    file.entries.insert(id, (hex.to_string(), next));
    while file.entries.len() > MAX_DIGESTS {
        let oldest = file
            .entries
            .iter()
            .min_by_key(|(_, (_, n))| *n)
            .map(|(k, _)| k.clone())
            .expect("non-empty");
        file.entries.remove(&oldest);
    }
    let path = dir.join(DIGESTS);
    crate::output::write_json(&path, &file).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn age(path: &Path) {
        let old = std::time::SystemTime::now() - std::time::Duration::from_secs(60);
        std::fs::File::options()
            .write(true)
            .open(path)
            .unwrap()
            .set_modified(old)
            .unwrap();
    }

    #[test]
    fn digests_are_reused_until_the_file_changes() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path().join("cache");
        let file = dir.path().join("a.bin");
        std::fs::write(&file, b"first contents").unwrap();
        age(&file);
        let digest =
            |bytes: &[u8]| FileDigest::in_dir(Some(cache.clone()), &file).sha256(&file, bytes);
        let first = digest(b"first contents");
        assert_eq!(first, sha256_hex(b"first contents"));
        assert!(cache.join(DIGESTS).is_file(), "the digest was not stored");
        // A hit answers from the cache: the bytes handed in are not hashed again.
        assert_eq!(digest(b"not what the file holds"), first);
        // A changed file (size and mtime) is hashed again.
        std::fs::write(&file, b"second, longer contents").unwrap();
        age(&file);
        let second = digest(b"second, longer contents");
        assert_eq!(second, sha256_hex(b"second, longer contents"));
        assert_ne!(second, first);
    }

    #[test]
    fn fresh_or_changed_files_are_not_stored() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path().join("cache");
        let file = dir.path().join("b.bin");
        std::fs::write(&file, b"just written").unwrap();
        let d = FileDigest::in_dir(Some(cache.clone()), &file);
        assert_eq!(
            d.sha256(&file, b"just written"),
            sha256_hex(b"just written")
        );
        assert!(
            !cache.join(DIGESTS).exists(),
            "a file modified just now was stored"
        );
        // Identity taken, then the file changes before the hash: computed, not stored.
        age(&file);
        let d = FileDigest::in_dir(Some(cache.clone()), &file);
        std::fs::write(&file, b"rewritten meanwhile").unwrap();
        age(&file);
        std::fs::File::options().append(true).open(&file).unwrap();
        assert_eq!(d.sha256(&file, b"old bytes"), sha256_hex(b"old bytes"));
        assert!(!cache.join(DIGESTS).exists());
        // No cache folder: plain hashing.
        let d = FileDigest::in_dir(None, &file);
        assert_eq!(d.sha256(&file, b"x"), sha256_hex(b"x"));
    }

    #[test]
    fn the_cache_keeps_the_newest_entries() {
        let dir = tempfile::tempdir().unwrap();
        for i in 0..(MAX_DIGESTS + 3) {
            store_digest(dir.path(), format!("id{i}"), "00").unwrap();
        }
        let file = read_digests(dir.path());
        assert_eq!(file.entries.len(), MAX_DIGESTS);
        assert!(!file.entries.contains_key("id0") && !file.entries.contains_key("id2"));
        assert!(file.entries.contains_key(&format!("id{}", MAX_DIGESTS + 2)));
    }
}
