//! DFMF reader and writer: bit-identical round trips over every variant, and clean errors
//! (field and byte offset, no panic) for corrupt files.

mod common;

use btfgpu::directions::DirectionSet;
use btfgpu::formats::dfmf::{DfmfError, FactorizedBtf, Header};
use btfgpu::formats::Scalar;
use common::*;
use rand::Rng;

fn bytes_of(btf: &FactorizedBtf) -> Vec<u8> {
    let mut v = Vec::new();
    btf.write_to(&mut v).unwrap();
    v
}

fn small(scalar: Scalar, seed: u64) -> FactorizedBtf {
    // 5 x 3 texels: odd height exercises the bottom-up flip's middle row.
    random_btf(
        &ubo_subset(4),
        &ubo_subset(3),
        5,
        3,
        [4, 2, 3],
        scalar,
        seed,
    )
}

#[test]
fn round_trip_is_bit_identical_for_every_scalar_version_and_signature() {
    let dir = scratch("dfmf-round-trip");
    for (i, scalar) in [Scalar::F16, Scalar::F32, Scalar::F64]
        .into_iter()
        .enumerate()
    {
        for version in 1..=4 {
            for rotations in [None, Some(vec![]), Some(vec![[0.5f32; 9], [0.25; 9]])] {
                let mut btf = small(scalar, i as u64 * 10 + version as u64);
                btf.header.version = version;
                btf.header.cosine_flag = version > 1;
                btf.header.xml = if version > 2 {
                    b"<x/>".to_vec()
                } else {
                    vec![]
                };
                if version <= 3 {
                    btf.header.channel_names.clear();
                }
                btf.rotations = rotations.clone();
                let path = dir.join(format!("v{version}-{}.btf", scalar.size()));
                btf.write(&path).unwrap();
                let back = FactorizedBtf::read(&path).unwrap();
                assert_eq!(back, btf, "scalar {scalar:?} version {version}");
                // Bit-identical bytes too.
                assert_eq!(std::fs::read(&path).unwrap(), bytes_of(&back));
            }
        }
    }
}

#[test]
fn texel_rows_are_stored_bottom_up() {
    let btf = small(Scalar::F32, 7);
    let bytes = bytes_of(&btf);
    let ch = &btf.channels[2];
    let c = ch.components;
    // The last channel's SxV ends the file: its first stored row is image row height-1.
    let sxv_bytes = btf.texels() * c * 4;
    let start = bytes.len() - sxv_bytes;
    let first: Vec<f32> = bytes[start..start + btf.width * c * 4]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    let bottom = (btf.height - 1) * btf.width * c;
    let expect: Vec<f32> = ch.sxv[bottom..bottom + btf.width * c]
        .iter()
        .map(|&x| x as f32)
        .collect();
    assert_eq!(first, expect);
}

#[test]
fn truncation_at_every_offset_is_a_clean_error() {
    let bytes = bytes_of(&small(Scalar::F16, 3));
    for cut in 0..bytes.len() {
        match FactorizedBtf::from_bytes(&bytes[..cut], "cut.btf") {
            Err(DfmfError::Truncated { offset, field, .. }) => {
                assert!(offset <= cut as u64, "{field} at {offset} > {cut}");
            }
            Err(DfmfError::Signature { .. }) if cut < 9 => {}
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
}

#[test]
fn wrong_signature_trailing_bytes_and_bad_version() {
    let bytes = bytes_of(&small(Scalar::F32, 4));
    let mut b = bytes.clone();
    b[3] = b'X';
    let e = FactorizedBtf::from_bytes(&b, "sig.btf").unwrap_err();
    assert!(matches!(e, DfmfError::Signature { .. }), "{e}");
    assert!(e.to_string().contains("sig.btf"));

    let mut b = bytes.clone();
    b.extend_from_slice(&[0, 1, 2]);
    let e = FactorizedBtf::from_bytes(&b, "trail.btf").unwrap_err();
    match e {
        DfmfError::TrailingBytes { count, offset, .. } => {
            assert_eq!(count, 3);
            assert_eq!(offset, bytes.len() as u64);
        }
        other => panic!("{other:?}"),
    }

    let mut b = bytes.clone();
    b[14..18].copy_from_slice(&9u32.to_le_bytes()); // version, after "!DFMF08FCR" + size
    let e = FactorizedBtf::from_bytes(&b, "ver.btf").unwrap_err();
    assert!(e.to_string().contains("header version"), "{e}");
    assert!(e.to_string().contains("offset 14"), "{e}");
}

/// Offset of the first channel's `scalar_size` byte in a file written by btfgpu.
fn first_channel_offset(btf: &FactorizedBtf) -> usize {
    let header = 10 + btf.header.byte_size() as usize;
    let dirs = 4 + btf.views.len() * (8 + 4 + btf.lights.len() * 8);
    let rot = 4 + btf.rotations.as_ref().unwrap().len() * 36;
    header + dirs + 8 + rot + 8 + 12 + 36
}

#[test]
fn absurd_counts_are_rejected_before_allocating() {
    let btf = small(Scalar::F16, 5);
    let bytes = bytes_of(&btf);
    let ch0 = first_channel_offset(&btf);
    assert_eq!(bytes[ch0], 2, "layout arithmetic");
    for (what, at, value, needle) in [
        ("components 2^31", ch0 + 1, 1u32 << 31, "channel factors"),
        ("components max", ch0 + 1, u32::MAX, "channel factors"),
        ("rows", ch0 + 5, 13, "rows"),
        ("cols", ch0 + 9, 16, "cols"),
        (
            "view count",
            10 + btf.header.byte_size() as usize,
            u32::MAX,
            "views",
        ),
    ] {
        let mut b = bytes.clone();
        b[at..at + 4].copy_from_slice(&value.to_le_bytes());
        let e = FactorizedBtf::from_bytes(&b, "absurd.btf").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains(needle), "{what}: {msg}");
        assert!(msg.contains("offset"), "{what}: {msg}");
    }
    // A scalar size that does not exist.
    let mut b = bytes.clone();
    b[ch0] = 3;
    let e = FactorizedBtf::from_bytes(&b, "scalar.btf").unwrap_err();
    assert!(e.to_string().contains("scalar size 3"), "{e}");
}

#[test]
fn header_size_mismatch_is_rejected() {
    let bytes = bytes_of(&small(Scalar::F16, 6));
    let mut b = bytes.clone();
    let size = u32::from_le_bytes(b[10..14].try_into().unwrap());
    b[10..14].copy_from_slice(&(size + 4).to_le_bytes());
    let e = FactorizedBtf::from_bytes(&b, "hdr.btf").unwrap_err();
    assert!(e.to_string().contains("header size"), "{e}");
}

#[test]
fn random_corruptions_never_panic() {
    let bytes = bytes_of(&small(Scalar::F16, 8));
    let mut r = rng(99);
    for _ in 0..3000 {
        let mut b = bytes.clone();
        for _ in 0..r.random_range(1..6) {
            let i = r.random_range(0..b.len());
            b[i] = r.random();
        }
        if r.random_bool(0.3) {
            b.truncate(r.random_range(0..b.len()));
        }
        // Either parses (a flipped factor byte is still a valid file) or errors cleanly.
        let _ = FactorizedBtf::from_bytes(&b, "fuzz.btf");
    }
}

#[test]
fn writer_refuses_inconsistent_btf_and_leaves_no_file() {
    let dir = scratch("dfmf-inconsistent");
    let mut btf = small(Scalar::F16, 9);
    btf.channels[1].u.pop();
    let path = dir.join("bad.btf");
    let e = btf.write(&path).unwrap_err();
    assert!(e.to_string().contains("channel 1"), "{e}");
    assert!(files_in(&dir).is_empty(), "{:?}", files_in(&dir));
}

#[test]
fn ubo2014_layout_file_with_info_and_render() {
    let dir = scratch("dfmf-ubo2014");
    let set = DirectionSet::ubo2014();
    let btf = random_btf(&set, &set, 6, 4, [3, 2, 2], Scalar::F16, 11);
    let path = dir.join("leather05_W6xH4_L151xV151.btf");
    btf.write(&path).unwrap();
    let json = btfgpu_ok(&["info", s(&path), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["width"], 6);
    assert_eq!(v["height"], 4);
    assert_eq!(v["views"], 151);
    assert_eq!(v["lights"], 151);
    assert_eq!(v["color_model"], 11);
    assert_eq!(v["cosine_flag"], false);
    assert_eq!(v["channels"][0]["components"], 3);
    assert_eq!(v["channels"][1]["scalar_size"], 2);
    assert_eq!(v["channels"][2]["name"], "V");
    let text = btfgpu_ok(&["info", s(&path)]);
    assert!(text.contains("151 views x 151 lights"), "{text}");

    // Render the pair nearest to view (45, 21) and light (11, 14): (45, 20) and (11, 15).
    let out = dir.join("img.exr");
    btfgpu_ok(&[
        "render",
        s(&path),
        "--view",
        "45,21",
        "--light",
        "11,14",
        "--out",
        s(&out),
    ]);
    let img = btfgpu::formats::image::read_exr_channels(&out, &["R", "G", "B"]).unwrap();
    let v = 1 + 6 + 12 + 12 + 12 + 1;
    assert_eq!(set.get(v).to_degrees(), (45.0, 20.0));
    let expect = btfgpu::formats::decode::decode_rgb(&btf, v, 1).unwrap();
    assert_eq!((img.width, img.height), (6, 4));
    assert_eq!(img.data, expect.data);
    let png = dir.join("img.png");
    btfgpu_ok(&[
        "render",
        s(&path),
        "--view",
        "0,0",
        "--light",
        "0,0",
        "--out",
        s(&png),
    ]);
    // The nearest pair (both at the pole), tone-mapped at exposure 1.
    let (v, l) = btfgpu::formats::decode::nearest_pair(
        &btf,
        btfgpu::directions::Direction::new(0.0, 0.0),
        btfgpu::directions::Direction::new(0.0, 0.0),
    );
    let expect = dir.join("expect.png");
    let rgb = btfgpu::formats::decode::decode_rgb(&btf, v, l).unwrap();
    btfgpu::formats::image::write_rgb(&expect, &rgb, 1.0).unwrap();
    let got = image::open(&png).unwrap().to_rgb8();
    assert_eq!(got.dimensions(), (6, 4));
    assert_eq!(got, image::open(&expect).unwrap().to_rgb8());
}

#[test]
fn header_defaults_declare_three_named_channels() {
    let h = Header::default();
    assert_eq!(h.channel_count(), 3);
    assert_eq!(h.version, 4);
}

#[test]
fn stream_writer_in_pieces_equals_whole_file() {
    use btfgpu::formats::dfmf::StreamWriter;
    let dir = scratch("dfmf-stream");
    for (scalar, w, h) in [(Scalar::F16, 5usize, 3usize), (Scalar::F32, 7, 4)] {
        let btf = random_btf(&ubo_subset(3), &ubo_subset(2), w, h, [4, 2, 3], scalar, 77);
        let whole = dir.join("whole.btf");
        btf.write(&whole).unwrap();
        let mut skeleton = btf.clone();
        for ch in &mut skeleton.channels {
            ch.sxv.clear();
        }
        let path = dir.join(format!("stream-{}.btf", scalar.size()));
        let mut sw = StreamWriter::create(&path, &skeleton).unwrap();
        // Pieces of uneven length across row boundaries, in reverse order.
        let texels = w * h;
        let cuts = [0, 2, 3, 9, 10, texels];
        for c in (0..3).rev() {
            let k = btf.channels[c].components;
            for p in (0..cuts.len() - 1).rev() {
                let (t0, t1) = (cuts[p], cuts[p + 1].min(texels));
                let vals: Vec<f32> = btf.channels[c].sxv[t0 * k..t1 * k]
                    .iter()
                    .map(|&x| x as f32)
                    .collect();
                sw.write_texels(c, t0, &vals).unwrap();
            }
        }
        assert!(!path.exists(), "no file before finish");
        sw.finish().unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            std::fs::read(&whole).unwrap()
        );
        // U handed in as matrices (written in row blocks) gives the same bytes.
        let u: Vec<faer::Mat<f64>> = btf
            .channels
            .iter()
            .map(|ch| {
                let rows = ch.u.len() / ch.components;
                faer::Mat::from_fn(rows, ch.components, |i, j| ch.u[i * ch.components + j])
            })
            .collect();
        let mut bare = skeleton.clone();
        for ch in &mut bare.channels {
            ch.u.clear();
        }
        let refs: Vec<_> = u.iter().map(|m| m.as_ref()).collect();
        let path_u = dir.join(format!("stream-u-{}.btf", scalar.size()));
        assert!(
            StreamWriter::create_with_u(&path_u, &skeleton, &refs).is_err(),
            "U given twice was accepted"
        );
        let mut sw = StreamWriter::create_with_u(&path_u, &bare, &refs).unwrap();
        for c in 0..3 {
            let vals: Vec<f32> = btf.channels[c].sxv.iter().map(|&x| x as f32).collect();
            sw.write_texels(c, 0, &vals).unwrap();
        }
        sw.finish().unwrap();
        assert_eq!(
            std::fs::read(&path_u).unwrap(),
            std::fs::read(&whole).unwrap()
        );
    }
    // An incomplete stream is refused and leaves nothing.
    let btf = random_btf(
        &ubo_subset(2),
        &ubo_subset(2),
        3,
        2,
        [2, 2, 2],
        Scalar::F16,
        5,
    );
    let mut skeleton = btf.clone();
    for ch in &mut skeleton.channels {
        ch.sxv.clear();
    }
    let path = dir.join("partial.btf");
    let mut sw = StreamWriter::create(&path, &skeleton).unwrap();
    sw.write_texels(0, 0, &[0.0; 4]).unwrap();
    let e = sw.finish().unwrap_err();
    assert!(
        e.to_string().contains("channel 0: 2 of 6 texels written"),
        "{e}"
    );
    assert!(!path.exists());
    assert!(
        files_in(&dir).iter().all(|f| !f.contains("partial-")),
        "{:?}",
        files_in(&dir)
    );
}

#[test]
fn render_interpolates_on_cpu_and_gpu_alike() {
    use btfgpu::formats::image::read_exr_channels;
    let dir = scratch("render-interpolate");
    let set = btfgpu::directions::DirectionSet::ubo2014();
    let btf = random_btf(&set, &set, 13, 7, [4, 3, 3], Scalar::F32, 5);
    let path = dir.join("m.btf");
    btf.write(&path).unwrap();
    let render = |name: &str, view: &str, light: &str, extra: &[&str]| {
        let out = dir.join(name);
        let mut args = vec![
            "render",
            s(&path),
            "--view",
            view,
            "--light",
            light,
            "--out",
            s(&out),
        ];
        args.extend_from_slice(extra);
        btfgpu_ok(&args);
        read_exr_channels(&out, &["R", "G", "B"]).unwrap().data
    };
    // Between stored directions: CPU and GPU interpolate alike, and not as nearest does.
    let (v, l) = ("33,41", "52,200");
    let cpu = render("cpu.exr", v, l, &["--interpolate", "--backend", "cpu"]);
    let gpu = render("gpu.exr", v, l, &["--interpolate", "--backend", "gpu"]);
    let nearest = render("near.exr", v, l, &["--backend", "cpu"]);
    let num: f64 = cpu
        .iter()
        .zip(&gpu)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum();
    let den: f64 = cpu.iter().map(|a| (*a as f64).powi(2)).sum();
    assert!(
        (num / den).sqrt() <= 1e-5,
        "cpu vs gpu {}",
        (num / den).sqrt()
    );
    assert_ne!(cpu, nearest);
    // At a stored pair, interpolation gives the stored image.
    let (vs, ls) = ("45,0", "30,15");
    let a = render("a.exr", vs, ls, &["--interpolate", "--backend", "cpu"]);
    let b = render("b.exr", vs, ls, &["--backend", "cpu"]);
    assert_eq!(a, b);
    // A 2 x 3 contact sheet: 3 images across, 2 down, 1-texel gaps (13 x 7 texels each);
    // its second image is the one at view 0 and light azimuth 120 at zenith 45.
    let sheet = dir.join("sheet.exr");
    btfgpu_ok(&[
        "render",
        s(&path),
        "--sheet",
        "2x3",
        "--interpolate",
        "--backend",
        "gpu",
        "--out",
        s(&sheet),
    ]);
    let img = read_exr_channels(&sheet, &["R", "G", "B"]).unwrap();
    assert_eq!((img.width, img.height), (3 * 13 + 4, 2 * 7 + 3));
    let one = render(
        "one.exr",
        "0,0",
        "45,120",
        &["--interpolate", "--backend", "cpu"],
    );
    let (ox, oy) = (1 + 13 + 1, 1);
    for y in 0..7 {
        for x in 0..13 {
            for c in 0..3 {
                let got = img.data[((oy + y) * img.width + ox + x) * 3 + c];
                let want = one[(y * 13 + x) * 3 + c];
                assert!(
                    (got - want).abs() <= 1e-5 * want.abs().max(1e-3),
                    "{x},{y},{c}"
                );
            }
        }
    }
    for bad in ["3", "0x2", "2x65", "axb"] {
        let o = btfgpu(&[
            "render",
            s(&path),
            "--sheet",
            bad,
            "--out",
            s(&dir.join("x.png")),
        ]);
        assert!(!o.status.success(), "{bad}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("sheet"),
            "{bad}"
        );
    }
}
