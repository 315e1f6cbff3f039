//! Captures read a row block at a time: the EXR row reader against the whole-image reader
//! in every block layout, masked rows against whole masked images, and reconstructions
//! streamed in many uneven blocks against one block (bitwise, on both backends, given and
//! automatic weights).

mod common;

use std::path::Path;

use btfgpu::basis::{Basis, BasisChannel};
use btfgpu::capture::{Capture, Kind, Manifest, MANIFEST};
use btfgpu::formats::image::{read_exr_channels, ExrRows, Image};
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{
    block_rows, load_rows, load_stack, reconstruct_capture, sample_rows, Backend, Options,
};
use btfgpu::solve::{AutoLambda, Lambda, LambdaSetting};
use common::*;
use exr::prelude::*;
use faer::Mat;
use rand::seq::SliceRandom;
use rand::Rng;

/// Writes a float/half EXR with channels `names` in the given block layout.
#[allow(clippy::too_many_arguments)] // the file, its size, channels and encoding
fn write_with(
    path: &Path,
    w: usize,
    h: usize,
    names: &[&str],
    half: bool,
    blocks: Blocks,
    compression: Compression,
    seed: u64,
) {
    let mut r = rng(seed);
    let chans: Vec<AnyChannel<FlatSamples>> = names
        .iter()
        .map(|n| {
            let v: Vec<f32> = (0..w * h).map(|_| r.random::<f32>() * 4.0 - 1.0).collect();
            let samples = if half {
                FlatSamples::F16(v.into_iter().map(f16::from_f32).collect())
            } else {
                FlatSamples::F32(v)
            };
            AnyChannel::new(*n, samples)
        })
        .collect();
    let encoding = Encoding {
        compression,
        blocks,
        line_order: LineOrder::Increasing,
    };
    let layer = Layer::new(
        (w, h),
        LayerAttributes::default(),
        encoding,
        AnyChannels::sort(chans.into_iter().collect()),
    );
    exr::image::Image::from_layer(layer)
        .write()
        .to_file(path)
        .unwrap();
}

/// Rows `rows` of channel `c` of an interleaved image.
fn rows_of(img: &Image, c: usize, rows: &[usize]) -> Vec<f32> {
    rows.iter()
        .flat_map(|&y| {
            (0..img.width).map(move |x| img.data[(y * img.width + x) * img.channels + c])
        })
        .collect()
}

#[test]
fn exr_rows_equal_the_whole_image_in_every_block_layout() {
    let dir = scratch("exr-rows");
    let (w, h) = (37, 29); // not multiples of 16-line blocks or 8 x 8 tiles
    let layouts = [
        ("rle-scanlines", Blocks::ScanLines, Compression::RLE),
        ("zip16", Blocks::ScanLines, Compression::ZIP16),
        ("zip1", Blocks::ScanLines, Compression::ZIP1),
        ("piz32", Blocks::ScanLines, Compression::PIZ),
        ("tiles-8x8", Blocks::Tiles(Vec2(8, 8)), Compression::ZIP16),
        (
            "tiles-16x4",
            Blocks::Tiles(Vec2(16, 4)),
            Compression::Uncompressed,
        ),
    ];
    let mut r = rng(7);
    for (i, (name, blocks, compression)) in layouts.into_iter().enumerate() {
        for half in [false, true] {
            let path = dir.join(format!("{name}-{half}.exr"));
            write_with(
                &path,
                w,
                h,
                &["B", "G", "R"],
                half,
                blocks,
                compression,
                i as u64,
            );
            let whole = read_exr_channels(&path, &["R", "G", "B"]).unwrap();
            for trial in 0..6 {
                let mut rows: Vec<usize> = (0..h).collect();
                rows.shuffle(&mut r);
                rows.truncate([1, 2, 5, 16, 17, h][trial]);
                rows.sort_unstable();
                // Contiguous ranges as well as scattered rows.
                if trial == 3 {
                    rows = (5..21).collect();
                }
                let f = ExrRows::open(&path).unwrap();
                assert_eq!((f.width, f.height), (w, h));
                // Asked in a different order than stored: planes follow the names.
                let planes = f.read(&["G", "R"], &rows).unwrap();
                for (p, c) in [(0, 1), (1, 0)] {
                    assert_eq!(
                        planes[p].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        rows_of(&whole, c, &rows)
                            .iter()
                            .map(|v| v.to_bits())
                            .collect::<Vec<_>>(),
                        "{name} half={half} rows {rows:?} channel {c}"
                    );
                }
            }
            // No rows: empty planes.
            let none = ExrRows::open(&path).unwrap().read(&["R"], &[]).unwrap();
            assert_eq!(none, vec![Vec::<f32>::new()]);
        }
    }
    // Errors name the file and what is wrong.
    let path = dir.join("zip16-false.exr");
    let p = path.display().to_string();
    for (rows, needle) in [
        (vec![3, 29], "row 29 asked for, the image has 29 rows"),
        (vec![4, 4], "not strictly increasing"),
        (vec![5, 2], "not strictly increasing"),
    ] {
        let e = ExrRows::open(&path)
            .unwrap()
            .read(&["R"], &rows)
            .unwrap_err()
            .to_string();
        assert!(e.contains(&p) && e.contains(needle), "{e}");
    }
    let e = ExrRows::open(&path)
        .unwrap()
        .read(&["Y"], &[0])
        .unwrap_err()
        .to_string();
    assert!(e.contains(&p) && e.contains("missing channel 'Y'"), "{e}");
    let junk = dir.join("junk.exr");
    std::fs::write(&junk, b"not an exr file at all").unwrap();
    let e = ExrRows::open(&junk).err().unwrap().to_string();
    assert!(e.contains(&junk.display().to_string()), "{e}");
}

const W: usize = 13;
const H: usize = 11;

/// A random basis on 12 x 12 directions and a capture of 40 images (every fifth rgb),
/// a third of them masked, with non-finite values under their masks.
fn setup(dir: &Path, seed: u64) -> (Basis, Capture) {
    let mut r = rng(seed);
    let set = ubo_subset(12);
    let channels = [7, 5, 5].map(|k| BasisChannel {
        u: Mat::from_fn(144, k, |_, _| r.random::<f64>() - 0.5),
        sigma: vec![1.0; k],
        mean: None,
    });
    let basis = Basis {
        views: set.clone(),
        lights: set.clone(),
        channels,
        materials: vec!["random".into()],
        residual: None,
    };
    let bpath = dir.join("class.basis");
    basis.save(&bpath).unwrap();
    let basis = Basis::load(&bpath).unwrap();
    let cap = dir.join("capture");
    let mut wr = btfgpu::capture::CaptureWriter::new(&cap, W, H, Scalar::F32).unwrap();
    let mut masked = Vec::new();
    for i in 0..40 {
        let kind = if i % 5 == 4 { Kind::Rgb } else { Kind::Mono };
        let ch = if kind == Kind::Rgb { 3 } else { 1 };
        let mask: Vec<bool> = (0..W * H)
            .map(|_| i % 3 != 0 || r.random_bool(0.9))
            .collect();
        let data: Vec<f32> = (0..W * H * ch)
            .map(|j| match mask[j / ch] {
                true => 0.05 + r.random::<f32>(),
                false => [f32::NAN, f32::INFINITY, 0.3][j % 3],
            })
            .collect();
        let (v, l) = (
            set.get(r.random_range(0..12)),
            set.get(r.random_range(0..12)),
        );
        let img = Image {
            width: W,
            height: H,
            channels: ch,
            data,
        };
        let file = wr.next_file_name();
        wr.add(kind, v, l, &img).unwrap();
        if i % 3 == 0 {
            masked.push((file, mask));
        }
    }
    let out = wr.finish().unwrap();
    // Masks for every third image, written beside and named in the manifest.
    let mpath = out.join(MANIFEST);
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    for (file, mask) in &masked {
        let name = format!("mask-{file}");
        let m = Image {
            width: W,
            height: H,
            channels: 1,
            data: mask.iter().map(|&ok| if ok { 1.0 } else { 0.0 }).collect(),
        };
        btfgpu::formats::image::write_exr(&out.join(&name), &m, &["A"], Scalar::F16).unwrap();
        for e in manifest["images"].as_array_mut().unwrap() {
            if e["file"] == file.as_str() {
                e["mask"] = name.clone().into();
            }
        }
    }
    std::fs::write(&mpath, serde_json::to_vec(&manifest).unwrap()).unwrap();
    let _ = Manifest::parse(&std::fs::read(&mpath).unwrap(), "manifest").unwrap();
    (basis, Capture::open(&out).unwrap())
}

#[test]
fn capture_rows_equal_the_rows_of_whole_images_with_masks() {
    let dir = scratch("capture-rows");
    let (_, capture) = setup(&dir, 3);
    let whole = load_stack(&capture).unwrap();
    let mut any_masked = false;
    for rows in [vec![0], vec![2, 3, 4], vec![1, 6, 10], (0..H).collect()] {
        let part = load_rows(&capture, &rows).unwrap();
        assert_eq!(part.texels, W * rows.len());
        for (i, ((kind, planes), (wkind, wplanes))) in
            part.images.iter().zip(&whole.images).enumerate()
        {
            assert_eq!(kind, wkind);
            // The same as the full image reader, masks applied.
            let ci = capture.load(i).unwrap();
            for (c, plane) in planes.iter().enumerate() {
                for (j, &y) in rows.iter().enumerate() {
                    for x in 0..W {
                        let (t, tw) = (j * W + x, y * W + x);
                        let ok = ci.mask.as_ref().is_none_or(|m| m[tw]);
                        let expect = if ok {
                            ci.image.data[tw * ci.image.channels + c]
                        } else {
                            f32::NAN
                        };
                        any_masked |= !ok;
                        assert_eq!(
                            plane[t].to_bits(),
                            expect.to_bits(),
                            "image {i} plane {c} ({x}, {y})"
                        );
                        assert_eq!(plane[t].to_bits(), wplanes[c][tw].to_bits());
                    }
                }
            }
        }
    }
    assert!(any_masked, "the capture has masked pixels");
}

#[test]
fn block_and_sample_rows() {
    let dir = scratch("block-rows");
    let (_, capture) = setup(&dir, 4);
    // 32 mono + 8 rgb images: 56 planes of 13 f32 per row.
    let per_row = W * 56 * 4;
    assert_eq!(block_rows(&capture, per_row * 3), 3);
    assert_eq!(block_rows(&capture, per_row * 3 + per_row - 1), 3);
    assert_eq!(block_rows(&capture, 1), 1);
    assert_eq!(block_rows(&capture, usize::MAX), H);
    // Evenly spread, strictly increasing, inside the image, enough for the sample.
    for (w, h, texels) in [
        (256, 256, 2048),
        (2048, 2048, 2048),
        (16, 16, 2048),
        (5, 1000, 1),
    ] {
        let rows = sample_rows(w, h, texels);
        assert!(rows.windows(2).all(|p| p[0] < p[1]), "{rows:?}");
        assert!(*rows.last().unwrap() < h);
        assert!(
            rows.len() * w >= (8 * texels).min(w * h),
            "{w}x{h}: {rows:?}"
        );
        assert!(rows.len() <= h);
    }
    assert_eq!(sample_rows(256, 256, 2048).len(), 64);
    assert_eq!(sample_rows(16, 16, 2048), (0..16).collect::<Vec<_>>());
}

#[test]
fn streamed_in_uneven_blocks_equals_one_block_bitwise_on_both_backends() {
    let dir = scratch("streamed-blocks");
    let (basis, capture) = setup(&dir, 5);
    let per_row = W * 56 * 4;
    let auto = LambdaSetting::Auto(AutoLambda::default());
    let given = LambdaSetting::Given(Lambda {
        luminance: 0.3,
        color: 0.2,
    });
    for backend in [Backend::Cpu, Backend::Gpu] {
        for lambda in [given, auto] {
            let run = |block_rows_wanted: usize| {
                let options = Options {
                    lambda,
                    backend,
                    scalar: Scalar::F32,
                    block_bytes: per_row * block_rows_wanted,
                    ..Default::default()
                };
                let mut last = 0;
                let rec = reconstruct_capture(&basis, &capture, &options, &mut |d| {
                    assert!(d >= last && d <= W * H, "progress {d} after {last}");
                    last = d;
                })
                .unwrap();
                assert_eq!(last, W * H, "progress reaches every texel");
                rec
            };
            let one = run(H);
            // 4 rows a block: blocks of 4, 4 and 3 rows; then a row at a time.
            for (rows, blocks) in [(4, 3), (1, H)] {
                let many = run(rows);
                assert_eq!(many.report.blocks, blocks);
                assert_eq!(one.report.blocks, 1);
                assert_eq!(many.report.lambda, one.report.lambda);
                assert_eq!(many.report.flagged, one.report.flagged);
                for c in 0..3 {
                    let (a, b) = (&one.btf.channels[c].sxv, &many.btf.channels[c].sxv);
                    assert_eq!(a.len(), b.len());
                    let differ = a
                        .iter()
                        .zip(b)
                        .filter(|(x, y)| x.to_bits() != y.to_bits())
                        .count();
                    assert_eq!(
                        differ, 0,
                        "{backend:?} {lambda:?} {rows}-row blocks, channel {c}"
                    );
                }
            }
            assert!(
                one.report.flagged.iter().any(|f| f.partial > 0),
                "masks flag texels"
            );
        }
    }
}
