//! In-memory captures: images that never touched disk (the Python package's
//! `Capture.from_arrays`), read by [`Capture::load`] and [`Capture::load_rows`] exactly as
//! a folder's images are, so a reconstruction of one equals the reconstruction of the same
//! images written as a capture folder ([`Capture::write_folder`]) and opened.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{Capture, CaptureError, CaptureImage, CaptureWriter, Entry, Kind, Manifest, FORMAT};
use crate::directions::Direction;
use crate::formats::image::{self, Image};
use crate::formats::Scalar;

/// One image of an in-memory capture.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryImage {
    /// `Mono` (1 channel, luminance) or `Rgb` (3 channels).
    pub kind: Kind,
    /// View direction in the sample frame.
    pub view: Direction,
    /// Light direction in the sample frame.
    pub light: Direction,
    /// The pixels, interleaved, row 0 at the top.
    pub image: Image,
    /// Per-pixel validity (`width * height`, `true` = valid); `None`: all valid.
    pub mask: Option<Vec<bool>>,
}

/// The images of an in-memory capture, in manifest order.
pub(super) struct Memory(Vec<MemoryImage>);

impl std::fmt::Debug for Memory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Memory({} images)", self.0.len())
    }
}

/// The file name an in-memory image has in the manifest (and in a written folder).
fn file_name(i: usize) -> String {
    format!("img-{i:05}.exr")
}

/// The mask file name of an in-memory image.
fn mask_name(i: usize) -> String {
    format!("mask-{i:05}.exr")
}

impl Capture {
    /// A capture of images held in memory: `name` stands for the folder in error messages
    /// (e.g. `<arrays>`); the manifest gets the file names a written folder would have
    /// (`img-00000.exr`, ..., masks `mask-00000.exr`). Checks what [`Capture::open`] and
    /// [`Capture::load`] check of a folder: the manifest's sizes, count and directions,
    /// every image's size and channels against its kind, and that every valid pixel is
    /// finite.
    pub fn from_memory(
        name: &Path,
        width: usize,
        height: usize,
        images: Vec<MemoryImage>,
    ) -> Result<Capture, CaptureError> {
        let manifest = Manifest {
            format: FORMAT.into(),
            version: 1,
            width,
            height,
            images: images
                .iter()
                .enumerate()
                .map(|(i, m)| Entry {
                    file: file_name(i),
                    kind: m.kind,
                    view: m.view,
                    light: m.light,
                    mask: m.mask.as_ref().map(|_| mask_name(i)),
                })
                .collect(),
        };
        let mpath = name.join(super::MANIFEST).display().to_string();
        manifest.check(&mpath)?;
        let capture = Capture {
            dir: name.to_path_buf(),
            manifest,
            memory: None,
        };
        for (i, m) in images.iter().enumerate() {
            let path = name.join(file_name(i));
            capture.check_dims(&path, m.image.width, m.image.height)?;
            let want = m.kind.channel_names().len();
            if m.image.channels != want || m.image.data.len() != width * height * want {
                return Err(CaptureError::Manifest {
                    path: mpath.clone(),
                    message: format!(
                        "image {i}: {} channels ({} values), a {} image of {width}x{height} has {want} ({} values)",
                        m.image.channels,
                        m.image.data.len(),
                        m.kind.channel_names().join(""),
                        width * height * want
                    ),
                });
            }
            if let Some(mask) = &m.mask {
                if mask.len() != width * height {
                    return Err(CaptureError::Manifest {
                        path: mpath.clone(),
                        message: format!(
                            "image {i}: the mask has {} values, the image {}",
                            mask.len(),
                            width * height
                        ),
                    });
                }
            }
            for (idx, &v) in m.image.data.iter().enumerate() {
                let px = idx / want;
                if !v.is_finite() && m.mask.as_ref().is_none_or(|k| k[px]) {
                    return Err(CaptureError::NonFinite {
                        path: path.display().to_string(),
                        x: px % width,
                        y: px / width,
                        channel: idx % want,
                        value: v,
                    });
                }
            }
        }
        Ok(Capture {
            memory: Some(Arc::new(Memory(images))),
            ..capture
        })
    }

    /// Whether the images are held in memory ([`Capture::from_memory`]).
    pub fn in_memory(&self) -> bool {
        self.memory.is_some()
    }

    /// Writes the capture as a folder (`manifest.json`, f32 EXR images and masks) that
    /// [`Capture::open`] reads back to the same values, atomically as [`CaptureWriter`].
    pub fn write_folder(&self, dir: &Path) -> Result<PathBuf, CaptureError> {
        let m = &self.manifest;
        let mut writer = CaptureWriter::new(dir, m.width, m.height, Scalar::F32)?;
        for i in 0..self.len() {
            let img = self.load(i)?;
            writer.write_file(&img.entry.file, img.entry.kind, &img.image)?;
            if let (Some(name), Some(mask)) = (&img.entry.mask, &img.mask) {
                let plane = Image {
                    width: m.width,
                    height: m.height,
                    channels: 1,
                    data: mask.iter().map(|&v| f32::from(u8::from(v))).collect(),
                };
                image::write_exr(&writer.tmp.path().join(name), &plane, &["Y"], Scalar::F32)?;
            }
            writer.manifest.images.push(img.entry);
        }
        writer.finish()
    }
}

impl Memory {
    /// Image `i` as [`Capture::load`] gives it.
    pub(super) fn load(&self, entry: &Entry, i: usize) -> Result<CaptureImage, CaptureError> {
        let m = &self.0[i];
        Ok(CaptureImage {
            entry: entry.clone(),
            image: m.image.clone(),
            mask: m.mask.clone(),
        })
    }

    /// Rows of image `i` as planes, NaN where masked, as [`Capture::load_rows`] (the
    /// values were checked finite by [`Capture::from_memory`]).
    pub(super) fn load_rows(
        &self,
        kind: Kind,
        i: usize,
        width: usize,
        rows: &[usize],
    ) -> Result<(Kind, Vec<Vec<f32>>), CaptureError> {
        let m = &self.0[i];
        let c = m.image.channels;
        let planes = (0..c)
            .map(|ch| {
                let mut plane = Vec::with_capacity(width * rows.len());
                for &y in rows {
                    for x in 0..width {
                        let px = y * width + x;
                        let valid = m.mask.as_ref().is_none_or(|k| k[px]);
                        plane.push(if valid {
                            m.image.data[px * c + ch]
                        } else {
                            f32::NAN
                        });
                    }
                }
                plane
            })
            .collect();
        Ok((kind, planes))
    }

    /// An identity of the images: SHA-256 of the manifest's JSON and every image's and
    /// mask's values (not the digest of the same capture written as a folder).
    pub(super) fn digest(&self, manifest: &Manifest) -> String {
        use sha2::Digest;
        let mut hasher = sha2::Sha256::new();
        hasher.update(serde_json::to_vec(manifest).unwrap_or_default());
        for m in &self.0 {
            for v in &m.image.data {
                hasher.update(v.to_le_bytes());
            }
            if let Some(mask) = &m.mask {
                hasher.update(mask.iter().map(|&v| u8::from(v)).collect::<Vec<u8>>());
            }
        }
        hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn images() -> Vec<MemoryImage> {
        let (w, h) = (3, 2);
        vec![
            MemoryImage {
                kind: Kind::Mono,
                view: Direction::from_degrees(0.0, 0.0),
                light: Direction::from_degrees(30.0, 90.0),
                image: Image {
                    width: w,
                    height: h,
                    channels: 1,
                    data: (0..6).map(|v| v as f32 * 0.25).collect(),
                },
                mask: Some(vec![true, false, true, true, true, false]),
            },
            MemoryImage {
                kind: Kind::Rgb,
                view: Direction::from_degrees(45.0, 10.0),
                light: Direction::from_degrees(60.0, 200.0),
                image: Image {
                    width: w,
                    height: h,
                    channels: 3,
                    data: (0..18).map(|v| 1.0 + v as f32 / 7.0).collect(),
                },
                mask: None,
            },
        ]
    }

    #[test]
    fn memory_rows_equal_the_written_folders() {
        let cap = Capture::from_memory(Path::new("<arrays>"), 3, 2, images()).unwrap();
        assert!(cap.in_memory());
        let dir = tempfile::tempdir().unwrap();
        let out = cap.write_folder(&dir.path().join("cap")).unwrap();
        let disk = Capture::open(&out).unwrap();
        assert!(!disk.in_memory());
        assert!(disk.manifest.same_as(&cap.manifest));
        for i in 0..2 {
            for rows in [vec![0, 1], vec![1]] {
                let (ka, a) = cap.load_rows(i, &rows).unwrap();
                let (kb, b) = disk.load_rows(i, &rows).unwrap();
                assert_eq!(ka, kb);
                // NaN where masked: compare bit patterns.
                let bits = |p: &Vec<Vec<f32>>| -> Vec<Vec<u32>> {
                    p.iter()
                        .map(|v| v.iter().map(|x| x.to_bits()).collect())
                        .collect()
                };
                assert_eq!(bits(&a), bits(&b));
            }
            assert_eq!(cap.load(i).unwrap(), disk.load(i).unwrap());
        }
    }

    #[test]
    fn memory_images_are_checked() {
        let mut bad = images();
        bad[1].image.data[4] = f32::NAN;
        let e = Capture::from_memory(Path::new("<arrays>"), 3, 2, bad).unwrap_err();
        assert!(
            e.to_string()
                .contains("img-00001.exr: pixel (x 1, y 0) channel 1 is not finite"),
            "{e}"
        );
        // A NaN under the mask is allowed.
        let mut masked = images();
        masked[0].image.data[1] = f32::NAN;
        assert!(Capture::from_memory(Path::new("<arrays>"), 3, 2, masked).is_ok());
        let mut wrong = images();
        wrong[1].image.channels = 1;
        let e = Capture::from_memory(Path::new("<arrays>"), 3, 2, wrong).unwrap_err();
        assert!(e.to_string().contains("image 1: 1 channels"), "{e}");
        let e = Capture::from_memory(Path::new("<arrays>"), 4, 2, images()).unwrap_err();
        assert!(
            e.to_string()
                .contains("image is 3x2, the manifest says 4x2"),
            "{e}"
        );
        let mut up = images();
        up[0].light = Direction::from_degrees(120.0, 0.0);
        let e = Capture::from_memory(Path::new("<arrays>"), 3, 2, up).unwrap_err();
        assert!(
            e.to_string().contains("not in the sample hemisphere"),
            "{e}"
        );
    }
}
