//! Scale-out by texel tiles: `reconstruct --tile I/N` reconstructs row block `I` of `N`
//! of a capture (its weights, given or chosen, always from the whole capture, so every
//! tile of one capture has the same), and [`merge_tiles`] (`btfgpu merge`) joins the
//! tiles into the `.btf` one run would have written, refusing tiles that differ in basis,
//! weights, sampling (its rule, weights, prior and tap anchors), capture or texel range.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{sidecar_path, ReconstructError};
use crate::formats::dfmf::FactorizedBtf;

/// Texel tile `index` of `count` (0-based): the rows `[index H / count, (index + 1) H /
/// count)` of an image `H` rows high.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Tile {
    /// 0-based.
    pub index: usize,
    /// Tiles in all.
    pub count: usize,
}

impl Tile {
    /// Parses `I/N`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("tile {s:?} is not I/N (0-based index / count)"))?;
        let num = |x: &str| {
            x.trim()
                .parse::<usize>()
                .map_err(|_| format!("tile {s:?}: {x:?} is not a whole number"))
        };
        let (index, count) = (num(i)?, num(n)?);
        if count == 0 || index >= count {
            return Err(format!(
                "tile {s:?}: the index must be in 0..{count} (0-based) and the count at least 1"
            ));
        }
        Ok(Self { index, count })
    }

    /// The texel rows `[y0, y1)` of this tile in an image of `height` rows.
    pub fn rows(&self, height: usize) -> (usize, usize) {
        (
            self.index * height / self.count,
            (self.index + 1) * height / self.count,
        )
    }
}

/// The tile of a [`super::Provenance`].
#[derive(Clone, Debug, Serialize)]
pub struct TileProvenance {
    /// 0-based index.
    pub index: usize,
    /// Tiles in all.
    pub count: usize,
    /// Texel rows `[y0, y1)` of the capture.
    pub rows: [usize; 2],
    /// The capture's height.
    pub height: usize,
    /// Hex SHA-256 of the tile's `.btf`, so that `merge` takes only the file this sidecar
    /// describes (filled in once the file is written).
    pub sha256: String,
}

/// What [`merge_tiles`] joined.
#[derive(Clone, Debug, Serialize)]
pub struct MergeReport {
    /// The merged file.
    pub out: String,
    /// Its size, texels.
    pub width: usize,
    /// Its height.
    pub height: usize,
    /// The tiles, in order.
    pub tiles: Vec<String>,
    /// The backends (and GPU kernels) the tiles ran on, each once, in tile order. More
    /// than one means the merged coefficients agree with a one-run file only to f32
    /// rounding, not bitwise: pin `--backend` and `--kernel` on every tile of a job.
    pub backends: Vec<String>,
}

/// The first 12 hex digits of a digest, for messages.
fn short(hex: &str) -> &str {
    hex.get(..12).unwrap_or(hex)
}

fn tile_err(path: &Path, message: impl Into<String>) -> ReconstructError {
    ReconstructError::Tile {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// What must agree between the tiles of one capture, from each one's sidecar.
#[derive(Debug, PartialEq)]
struct Identity {
    basis_sha256: String,
    lambda: [u64; 2],
    sampling: String,
    capture_digest: String,
    capture: [u64; 3],
    scalar_size: u64,
}

struct TileFile {
    path: PathBuf,
    sha256: String,
    sidecar: serde_json::Value,
    identity: Identity,
    index: usize,
    count: usize,
    rows: [usize; 2],
    height: usize,
}

fn read_tile(path: &Path) -> Result<TileFile, ReconstructError> {
    let side = sidecar_path(path);
    let bytes = std::fs::read(&side).map_err(|e| {
        tile_err(
            &side,
            format!(
                "cannot read the tile's provenance sidecar ({}); merge needs the sidecar `reconstruct` writes beside every tile",
                crate::output::io_message(&e)
            ),
        )
    })?;
    parse_tile(&bytes, path, &side)
}

/// Checks a tile's provenance sidecar (`bytes`, as `merge` reads it beside the tile
/// `tile`): format, tile index, count and rows, and the identity fields; `Ok` when
/// `merge` would take it. The fuzzing and mutation tests' entry point.
pub fn check_tile_sidecar(bytes: &[u8], tile: &Path) -> Result<(), ReconstructError> {
    parse_tile(bytes, tile, &sidecar_path(tile)).map(|_| ())
}

fn parse_tile(bytes: &[u8], path: &Path, side: &Path) -> Result<TileFile, ReconstructError> {
    let side = side.to_path_buf();
    let v: serde_json::Value = serde_json::from_slice(bytes)
        .map_err(|e| tile_err(&side, format!("not a provenance sidecar: {e}")))?;
    if v["format"] != "btfgpu-provenance" {
        return Err(tile_err(&side, "not a btfgpu provenance sidecar"));
    }
    let t = &v["tile"];
    if t.is_null() {
        return Err(tile_err(
            path,
            "not a tile: it was reconstructed without --tile",
        ));
    }
    let us = |x: &serde_json::Value, what: &str| {
        x.as_u64()
            .map(|n| n as usize)
            .ok_or_else(|| tile_err(&side, format!("`{what}` is missing")))
    };
    let bits = |x: &serde_json::Value| x.as_f64().map_or(u64::MAX, f64::to_bits);
    let identity = Identity {
        basis_sha256: v["basis"]["sha256"]
            .as_str()
            .unwrap_or_default()
            .to_string(),
        lambda: [bits(&v["lambda"]["luminance"]), bits(&v["lambda"]["color"])],
        sampling: format!(
            "{}, weights {}, prior {}, anchors {:e}",
            // Tiles written before the rule was named `interpolated` say `barycentric`.
            match v["sampling"]["method"].as_str().unwrap_or_default() {
                "barycentric" => "interpolated",
                m => m,
            },
            v["sampling"]["weights"].as_str().unwrap_or("uniform"),
            v["sampling"]["prior"].as_str().unwrap_or("zero"),
            v["sampling"]["anchor"].as_f64().unwrap_or(0.0)
        ),
        capture_digest: v["capture"]["digest"]
            .as_str()
            .unwrap_or_default()
            .to_string(),
        capture: [
            v["capture"]["width"].as_u64().unwrap_or(0),
            v["capture"]["height"].as_u64().unwrap_or(0),
            v["capture"]["images"].as_u64().unwrap_or(0),
        ],
        scalar_size: v["scalar_size"].as_u64().unwrap_or(0),
    };
    Ok(TileFile {
        path: path.to_path_buf(),
        index: us(&t["index"], "tile.index")?,
        count: us(&t["count"], "tile.count")?,
        rows: [
            us(&t["rows"][0], "tile.rows")?,
            us(&t["rows"][1], "tile.rows")?,
        ],
        height: us(&t["height"], "tile.height")?,
        sha256: t["sha256"].as_str().unwrap_or_default().to_string(),
        sidecar: v,
        identity,
    })
}

/// Joins the tiles of one capture into `out` (and its sidecar `OUT.btf.json`), both
/// written atomically. Every tile of `0..N` must be given once, with its sidecar, and all
/// must agree in basis (SHA-256), weights, sampling (and prior), capture size and scalar type; their
/// `.btf` files must hold the same directions and basis rows.
pub fn merge_tiles(out: &Path, tiles: &[PathBuf]) -> Result<MergeReport, ReconstructError> {
    use crate::inputs::check_not_input;
    use crate::output::check_target;
    let out_sidecar = sidecar_path(out);
    let sidecars: Vec<PathBuf> = tiles.iter().map(|t| sidecar_path(t)).collect();
    let mut inputs: Vec<&Path> = tiles.iter().map(|p| p.as_path()).collect();
    inputs.extend(sidecars.iter().map(|p| p.as_path()));
    for o in [out, out_sidecar.as_path()] {
        check_target(o)?;
        check_not_input(o, &inputs)?;
    }
    if tiles.is_empty() {
        return Err(tile_err(out, "no tiles to merge"));
    }
    let mut files = tiles
        .iter()
        .map(|t| read_tile(t))
        .collect::<Result<Vec<_>, _>>()?;
    files.sort_by_key(|f| f.index);
    let first = &files[0];
    for f in &files[1..] {
        if f.identity != first.identity {
            // The capture first: another capture explains any other difference.
            let what = if f.identity.capture != first.identity.capture {
                "capture size"
            } else if f.identity.capture_digest != first.identity.capture_digest {
                "capture (its manifest or image files differ)"
            } else if f.identity.basis_sha256 != first.identity.basis_sha256 {
                "basis"
            } else if f.identity.lambda != first.identity.lambda {
                "lambda"
            } else if f.identity.sampling != first.identity.sampling {
                "sampling"
            } else {
                "precision"
            };
            return Err(tile_err(
                &f.path,
                format!(
                    "its {what} differs from that of {}: tiles of one reconstruction must share basis, lambda, sampling, capture and precision",
                    first.path.display()
                ),
            ));
        }
        if f.count != first.count || f.height != first.height {
            return Err(tile_err(
                &f.path,
                format!(
                    "it is a tile of {} (capture height {}), {} is one of {} (height {})",
                    f.count,
                    f.height,
                    first.path.display(),
                    first.count,
                    first.height
                ),
            ));
        }
    }
    let count = first.count;
    if count > first.height || first.identity.capture[1] != first.height as u64 {
        return Err(tile_err(
            &first.path,
            format!(
                "its sidecar says tile {}/{count} of a capture {} rows high (and {} in the capture's record): a capture splits into at most as many tiles as it has rows",
                first.index, first.height, first.identity.capture[1]
            ),
        ));
    }
    let given: Vec<usize> = files.iter().map(|f| f.index).collect();
    if given != (0..count).collect::<Vec<_>>() {
        // At most 10 named: a count from a damaged sidecar may be huge.
        let absent = (0..count).filter(|i| given.binary_search(i).is_err());
        let n_missing = (0..count).len().saturating_sub({
            let mut g: Vec<usize> = given.iter().copied().filter(|&i| i < count).collect();
            g.dedup();
            g.len()
        });
        let mut missing: Vec<String> = absent.take(10).map(|i| format!("{i}/{count}")).collect();
        if n_missing > missing.len() {
            missing.push(format!("... {n_missing} in all"));
        }
        let twice: Vec<String> = given
            .windows(2)
            .filter(|w| w[0] == w[1])
            .map(|w| format!("{}/{count}", w[0]))
            .collect();
        return Err(tile_err(
            out,
            format!(
                "the tiles do not make one capture: missing [{}], given twice [{}]",
                missing.join(", "),
                twice.join(", ")
            ),
        ));
    }
    let mut y = 0;
    for f in &files {
        let expect = Tile {
            index: f.index,
            count,
        }
        .rows(f.height);
        if f.rows != [expect.0, expect.1] || f.rows[0] != y {
            return Err(tile_err(
                &f.path,
                format!(
                    "its texel rows {:?} are not rows {:?} of tile {}/{count}",
                    f.rows, expect, f.index
                ),
            ));
        }
        y = f.rows[1];
    }
    // Each tile's `.btf` must be the file its sidecar was written for: hashed and parsed
    // from the same bytes.
    let btfs = files
        .iter()
        .map(|f| {
            let bytes = std::fs::read(&f.path).map_err(|e| {
                tile_err(&f.path, format!("cannot read it: {}", crate::output::io_message(&e)))
            })?;
            if f.sha256.is_empty() {
                return Err(tile_err(
                    &sidecar_path(&f.path),
                    "it records no SHA-256 of its tile (written by an older btfgpu): reconstruct the tile again",
                ));
            }
            let sha256 = crate::cache::sha256_hex(&bytes);
            if sha256 != f.sha256 {
                return Err(tile_err(
                    &f.path,
                    format!(
                        "it is not the file its sidecar {} describes (SHA-256 {} there, {} here): a tile and its sidecar must come from one `reconstruct --tile` run",
                        sidecar_path(&f.path).display(),
                        short(&f.sha256),
                        short(&sha256)
                    ),
                ));
            }
            FactorizedBtf::from_bytes(&bytes, &f.path.display().to_string()).map_err(Into::into)
        })
        .collect::<Result<Vec<_>, ReconstructError>>()?;
    let mut merged = btfs[0].clone();
    for (f, b) in files.iter().zip(&btfs) {
        let rows = f.rows[1] - f.rows[0];
        let same = b.width == merged.width
            && b.width as u64 == first.identity.capture[0]
            && b.height == rows
            && b.views == merged.views
            && b.lights == merged.lights
            && b.channels.len() == merged.channels.len()
            && b.channels
                .iter()
                .zip(&merged.channels)
                .all(|(x, m)| x.components == m.components && x.u == m.u);
        if !same {
            return Err(tile_err(
                &f.path,
                format!(
                    "its .btf ({} x {} texels) does not match its sidecar's capture width ({}) and rows ({rows}), or the other tiles' directions and basis rows",
                    b.width, b.height, first.identity.capture[0]
                ),
            ));
        }
    }
    merged.height = first.height;
    for (c, ch) in merged.channels.iter_mut().enumerate() {
        ch.sxv = btfs
            .iter()
            .flat_map(|b| b.channels[c].sxv.iter().copied())
            .collect();
    }
    let mut backends: Vec<String> = Vec::new();
    for f in &files {
        let b = f.sidecar["backend"]
            .as_str()
            .unwrap_or("unknown")
            .to_string();
        if !backends.contains(&b) {
            backends.push(b);
        }
    }
    merged.write(out)?;
    let mut side = first.sidecar.clone();
    if backends.len() > 1 {
        side["backend"] = serde_json::json!(format!("mixed: {}", backends.join("; ")));
    }
    side["tile_backends"] = serde_json::json!(files
        .iter()
        .map(|f| f.sidecar["backend"].clone())
        .collect::<Vec<_>>());
    side["output"] = serde_json::json!(out.display().to_string());
    side["tile"] = serde_json::Value::Null;
    side["merged_from"] = serde_json::json!(files
        .iter()
        .map(|f| f.path.display().to_string())
        .collect::<Vec<_>>());
    let written = crate::output::write_json(&out_sidecar, &side);
    if let Err(e) = written {
        let _ = std::fs::remove_file(out);
        return Err(e.into());
    }
    Ok(MergeReport {
        out: out.display().to_string(),
        width: merged.width,
        height: merged.height,
        tiles: files.iter().map(|f| f.path.display().to_string()).collect(),
        backends,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_parse_and_cover_the_rows_once() {
        assert_eq!(Tile::parse("2/5").unwrap(), Tile { index: 2, count: 5 });
        for bad in ["5/5", "1", "a/2", "0/0", "-1/3"] {
            assert!(Tile::parse(bad).is_err(), "{bad}");
        }
        for (h, n) in [(7usize, 3usize), (1, 1), (10, 10), (256, 7)] {
            let mut y = 0;
            for i in 0..n {
                let (a, b) = Tile { index: i, count: n }.rows(h);
                assert_eq!(a, y);
                assert!(b >= a);
                y = b;
            }
            assert_eq!(y, h);
        }
    }
}
