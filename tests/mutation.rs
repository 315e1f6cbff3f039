//! Seeded mutation test of the file parsers that read untrusted bytes: the DFMF reader
//! ([`FactorizedBtf::from_bytes`]), the basis reader ([`Basis::from_bytes`]), the capture
//! manifest ([`Manifest::parse`]), and the capture plan (`design::Design::parse`), the
//! provenance sidecar (`reconstruct::tile::check_tile_sidecar`,
//! `reconstruct::curve_from_sidecar`) and the Ward description (`fit::file::parse_description`).
//!
//! Small valid inputs are built here (DFMF header versions 1 to 4, f16/f32/f64 factors,
//! cosine flag off and on, with and without the `R` rotations signature; a few bases; a
//! few manifests; the plans, sidecars and Ward descriptions are the committed fuzz seeds,
//! `fuzz/corpus/{plan_reader,sidecar_reader,ward_description}`) and mutated byte by byte
//! (bit flips, byte sets, inserts, deletions, truncations, copied chunks, u32 count fields
//! set to extremes at the known field offsets and at random ones) and, for the JSON
//! formats and the basis's safetensors header, at the JSON level (huge, negative and
//! non-finite numbers, wrong types, deep nesting, missing and duplicate keys). 85,000
//! mutated inputs are parsed in all (40,000 DFMF, 15,000 basis, 15,000 manifest, 5,000
//! each of plan, sidecar and Ward description; at least [`MIN_MUTATIONS`]).
//!
//! Each parse (and, when it succeeds, a write-back and re-parse) must
//! - not panic (each runs under `catch_unwind`), and
//! - make no single allocation request larger than [`alloc_bound`]`(input length)` =
//!   64 MiB + 64 x the input's length in bytes. The inputs are at most a few KiB, so the
//!   bound is about 64 MiB; a parser that trusted a count field before checking it
//!   against the bytes left would ask for gigabytes. A counting global allocator
//!   (below) records the largest single request (`alloc`, `alloc_zeroed`, or the new size
//!   of a `realloc`) made by the parsing thread.
//!
//! A failure names the seed, the format, the mutation index and the operations applied,
//! and saves the input under the test target's tmp folder. The seed is
//! [`DEFAULT_SEED`] unless `BTFGPU_MUTATION_SEED` is set (decimal or `0x` hex); each
//! mutation gets its own RNG from (seed, format, index), so one index replays alone.
//!
//! `cargo test --test mutation -- --ignored write_fuzz_corpus` writes the seed corpus of
//! the fuzz targets (`fuzz/corpus/*`) from the same valid inputs.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use btfgpu::basis::{Basis, BasisChannel};
use btfgpu::capture::{Entry, Kind, Manifest};
use btfgpu::directions::{Direction, DirectionSet};
use btfgpu::formats::dfmf::{text80, Channel, FactorizedBtf, Header};
use btfgpu::formats::Scalar;
use faer::Mat;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::Value;

// ---------------------------------------------------------------------------------------
// Counting allocator

/// Wraps the system allocator and, while the current thread is tracking, records the
/// largest single allocation request that thread makes.
struct CountingAlloc;

thread_local! {
    /// (tracking on, largest request in bytes) for this thread.
    static TRACK: Cell<(bool, usize)> = const { Cell::new((false, 0)) };
}

fn note(size: usize) {
    let _ = TRACK.try_with(|t| {
        let (on, max) = t.get();
        if on && size > max {
            t.set((true, size));
        }
    });
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// Runs `f` with this thread's allocation tracking on; returns its result (or the panic
/// message) and the largest single allocation request it made.
fn tracked<T>(f: impl FnOnce() -> T) -> (Result<T, String>, usize) {
    TRACK.with(|t| t.set((true, 0)));
    let r = catch_unwind(AssertUnwindSafe(f));
    let (_, max) = TRACK.with(|t| t.replace((false, 0)));
    let r = r.map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "non-string panic payload".into())
    });
    (r, max)
}

/// The largest single allocation a parse of `len` input bytes may request:
/// 64 MiB + 64 x `len`.
pub fn alloc_bound(len: usize) -> usize {
    (64 << 20) + 64 * len
}

/// Mutated inputs parsed in all, over the three formats.
pub const MIN_MUTATIONS: usize = 20_000;

/// Seed used unless `BTFGPU_MUTATION_SEED` is set.
pub const DEFAULT_SEED: u64 = 0x5eed_b7f6_2026;

fn seed() -> u64 {
    match std::env::var("BTFGPU_MUTATION_SEED") {
        Ok(s) => {
            let s = s.trim();
            match s.strip_prefix("0x") {
                Some(h) => u64::from_str_radix(h, 16),
                None => s.parse(),
            }
            .expect("BTFGPU_MUTATION_SEED is a u64")
        }
        Err(_) => DEFAULT_SEED,
    }
}

/// The RNG of mutation `index` of format number `format`.
fn mutation_rng(seed: u64, format: u64, index: usize) -> StdRng {
    let mix = seed
        ^ format.wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (index as u64).wrapping_mul(0xd1b5_4a32_d192_ed03);
    StdRng::seed_from_u64(mix)
}

// ---------------------------------------------------------------------------------------
// Valid inputs

/// A named valid DFMF file and the byte offsets of its u32 count and size fields.
struct DfmfInput {
    name: String,
    bytes: Vec<u8>,
    u32_fields: Vec<usize>,
    /// Offsets of the channels' `scalar_size` bytes.
    scalar_bytes: Vec<usize>,
}

fn small_btf(
    version: u32,
    scalar: Scalar,
    cosine: bool,
    rotations: Option<Vec<[f32; 9]>>,
    channels: usize,
    seed: u64,
) -> FactorizedBtf {
    let mut r = StdRng::seed_from_u64(seed);
    let set = |v: &[[f32; 2]]| {
        DirectionSet::new(
            v.iter()
                .map(|a| Direction::new(a[0] as f64, a[1] as f64))
                .collect(),
        )
    };
    let views = set(&[[0.1f32, 0.2], [0.7, 1.5]]);
    let lights = set(&[[0.0f32, 0.0], [0.4, 3.0], [1.1, -2.0]]);
    let (width, height) = (3usize, 2usize);
    let rows = views.len() * lights.len();
    let texels = width * height;
    let chans: Vec<Channel> = (0..channels)
        .map(|ci| {
            let c = [3usize, 2, 2, 1][ci % 4];
            let mut val = |s: f64| scalar.round(s * (r.random::<f64>() - 0.5));
            Channel {
                scalar,
                components: c,
                sigma: (0..c)
                    .map(|k| scalar.round(1.0 / (1.0 + k as f64)))
                    .collect(),
                u: (0..rows * c).map(|_| val(2.0)).collect(),
                sxv: (0..texels * c).map(|_| val(1.0)).collect(),
            }
        })
        .collect();
    let header = Header {
        version,
        measurement_setup: text80("btfgpu mutation test"),
        image_sensor: text80("sensor"),
        light_source: text80("led"),
        ppmm: 12.5,
        rgb_scale: [1.0, 0.9, 1.1],
        cosine_flag: version > 1 && cosine,
        xml: if version > 2 {
            b"<btf><note>mutation</note></btf>".to_vec()
        } else {
            Vec::new()
        },
        channel_names: if version > 3 {
            ["Y", "U", "V", "W"][..channels]
                .iter()
                .map(|n| n.as_bytes().to_vec())
                .collect()
        } else {
            Vec::new()
        },
    };
    FactorizedBtf {
        header,
        rotations,
        views,
        lights,
        width,
        height,
        color_model: if channels == 3 { 11 } else { 0 },
        color_mean: [0.0; 3],
        color_transform: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        channels: chans,
    }
}

/// Offsets of every u32 count or size field and of every `scalar_size` byte in the file
/// `btf.write_to` writes (see the layout in `src/formats/dfmf.rs`).
fn dfmf_field_offsets(btf: &FactorizedBtf, len: usize) -> (Vec<usize>, Vec<usize>) {
    let h = &btf.header;
    let mut u32s = Vec::new();
    let mut scalars = Vec::new();
    let mut p = if btf.rotations.is_some() { 10 } else { 9 };
    u32s.extend([p, p + 4]); // header size, version
    p += 4 + 4 + 240 + 16;
    if h.version > 1 {
        u32s.push(p);
        p += 4;
    }
    if h.version > 2 {
        u32s.push(p);
        p += 4 + h.xml.len();
    }
    if h.version > 3 {
        u32s.push(p);
        p += 4;
        for n in &h.channel_names {
            u32s.push(p);
            p += 4 + n.len();
        }
    }
    u32s.push(p); // view count
    p += 4;
    for _ in btf.views.as_slice() {
        p += 8;
        u32s.push(p); // light count
        p += 4 + 8 * btf.lights.len();
    }
    u32s.extend([p, p + 4]); // width, height
    p += 8;
    if let Some(r) = &btf.rotations {
        u32s.push(p);
        p += 4 + 36 * r.len();
    }
    u32s.extend([p, p + 4]); // components, color model
    p += 8 + 48;
    for ch in &btf.channels {
        scalars.push(p);
        u32s.extend([p + 1, p + 5, p + 9]); // C, rows, cols
        p += 13 + ch.components * (1 + btf.rows() + btf.texels()) * ch.scalar.size() as usize;
    }
    assert_eq!(p, len, "layout arithmetic of the test");
    (u32s, scalars)
}

/// Valid DFMF files: every header version with every scalar type and (versions 2 to 4)
/// cosine flag, cycling through the three kinds of rotation block (no `R`, `R` with none,
/// `R` with two), and 1- and 4-channel version 4 files.
fn dfmf_inputs() -> Vec<DfmfInput> {
    let mut out = Vec::new();
    let rot_variants: [Option<Vec<[f32; 9]>>; 3] = [
        None,
        Some(Vec::new()),
        Some(vec![
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        ]),
    ];
    let rot_name = ["nor", "r0", "r2"];
    let mut k = 0usize;
    let mut add = |btf: FactorizedBtf, name: String| {
        let mut bytes = Vec::new();
        btf.write_to(&mut bytes).unwrap();
        let back = FactorizedBtf::from_bytes(&bytes, &name).expect("valid input parses");
        assert_eq!(back, btf, "{name}");
        let (u32_fields, scalar_bytes) = dfmf_field_offsets(&btf, bytes.len());
        out.push(DfmfInput {
            name,
            bytes,
            u32_fields,
            scalar_bytes,
        });
    };
    for version in 1..=4u32 {
        for scalar in [Scalar::F16, Scalar::F32, Scalar::F64] {
            let cosines: &[bool] = if version > 1 {
                &[false, true]
            } else {
                &[false]
            };
            for &cosine in cosines {
                let ri = k % 3;
                k += 1;
                let btf = small_btf(
                    version,
                    scalar,
                    cosine,
                    rot_variants[ri].clone(),
                    3,
                    k as u64,
                );
                let name = format!(
                    "v{version}-f{}-cos{}-{}.btf",
                    scalar.size() * 8,
                    cosine as u8,
                    rot_name[ri]
                );
                add(btf, name);
            }
        }
    }
    // Version 4 with other channel counts.
    add(
        small_btf(4, Scalar::F32, true, rot_variants[1].clone(), 1, 102),
        "v4-f32-cos1-r0-1ch.btf".into(),
    );
    add(
        small_btf(4, Scalar::F16, false, None, 4, 103),
        "v4-f16-cos0-nor-4ch.btf".into(),
    );
    out
}

/// A small basis: `views` x `lights` rows, per-channel ranks `ks`.
fn small_basis(views: usize, lights: usize, ks: [usize; 3], seed: u64) -> Basis {
    let mut r = StdRng::seed_from_u64(seed);
    let dirs = |n: usize, r: &mut StdRng| -> Vec<[f64; 2]> {
        (0..n)
            .map(|_| [r.random::<f64>() * 1.5, r.random::<f64>() * 6.0 - 3.0])
            .collect()
    };
    let views_v = dirs(views, &mut r);
    let lights_v = dirs(lights, &mut r);
    let rows = views * lights;
    let mk = |k: usize, r: &mut StdRng| BasisChannel {
        // Values representable in f32, as a written basis holds.
        u: Mat::from_fn(rows, k, |_, _| (r.random::<f32>() - 0.5) as f64),
        sigma: (0..k).map(|j| 2.0 / (1.0 + j as f64)).collect(),
        mean: None,
    };
    let channels = [mk(ks[0], &mut r), mk(ks[1], &mut r), mk(ks[2], &mut r)];
    Basis {
        views: DirectionSet::from_pairs(&views_v),
        lights: DirectionSet::from_pairs(&lights_v),
        channels,
        materials: (0..(seed as usize % 3 + 1))
            .map(|i| format!("material-{i}"))
            .collect(),
        residual: None,
    }
}

fn basis_inputs() -> Vec<(String, Vec<u8>)> {
    [
        ("basis-2x3-k321.safetensors", 2, 3, [3, 2, 1], 1),
        ("basis-1x1-k111.safetensors", 1, 1, [1, 1, 1], 2),
        ("basis-3x2-k402.safetensors", 3, 2, [4, 0, 2], 3),
        ("basis-2x2-k222.safetensors", 2, 2, [2, 2, 2], 4),
    ]
    .into_iter()
    .map(|(name, v, l, ks, seed)| {
        let b = small_basis(v, l, ks, seed);
        let bytes = b.to_bytes();
        let back = Basis::from_bytes(&bytes, name).expect("valid basis parses");
        assert_eq!(back, b, "{name}");
        (name.to_string(), bytes)
    })
    .collect()
}

fn manifest_inputs() -> Vec<(String, Vec<u8>)> {
    let entry = |i: usize, kind: Kind, mask: bool| Entry {
        file: format!("img-{i:05}.exr"),
        kind,
        view: Direction::from_degrees(15.0 * (i % 6) as f64, 30.0 * i as f64 - 90.0),
        light: Direction::from_degrees(90.0 - 10.0 * (i % 9) as f64, 12.5 * i as f64),
        mask: mask.then(|| format!("mask-{i:05}.exr")),
    };
    let m = |w: usize, h: usize, images: Vec<Entry>| Manifest {
        format: "btfgpu-capture".into(),
        version: 1,
        width: w,
        height: h,
        images,
    };
    let list = [
        (
            "mono-1.json",
            m(256, 256, vec![entry(0, Kind::Mono, false)]),
            true,
        ),
        (
            "rgb-mask-3.json",
            m(
                64,
                32,
                vec![
                    entry(0, Kind::Rgb, true),
                    entry(1, Kind::Rgb, false),
                    entry(2, Kind::Rgb, true),
                ],
            ),
            true,
        ),
        (
            "mixed-6-compact.json",
            m(
                7,
                5,
                (0..6)
                    .map(|i| entry(i, [Kind::Mono, Kind::Rgb][i % 2], i % 3 == 0))
                    .collect(),
            ),
            false,
        ),
        (
            "mono-12-compact.json",
            m(1, 1, (0..12).map(|i| entry(i, Kind::Mono, false)).collect()),
            false,
        ),
    ];
    list.into_iter()
        .map(|(name, man, pretty)| {
            let bytes = if pretty {
                serde_json::to_vec_pretty(&man).unwrap()
            } else {
                serde_json::to_vec(&man).unwrap()
            };
            let back = Manifest::parse(&bytes, name).expect("valid manifest parses");
            assert!(back.same_as(&man), "{name}");
            (name.to_string(), bytes)
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// Mutations

/// u32 values a count or size field is set to.
const EXTREMES: [u32; 12] = [
    0,
    1,
    2,
    3,
    0xff,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
    0x4000_0000,
];

fn extreme(r: &mut StdRng) -> u32 {
    if r.random_bool(0.85) {
        EXTREMES[r.random_range(0..EXTREMES.len())]
    } else {
        r.random()
    }
}

fn set_u32(b: &mut [u8], at: usize, v: u32) -> bool {
    if at + 4 <= b.len() {
        b[at..at + 4].copy_from_slice(&v.to_le_bytes());
        true
    } else {
        false
    }
}

/// One byte-level mutation of `b`; `fields` are known u32 field offsets (may be empty).
/// Returns a description.
fn byte_mutation(r: &mut StdRng, b: &mut Vec<u8>, fields: &[usize]) -> String {
    if b.is_empty() {
        let n = r.random_range(1..16);
        b.extend((0..n).map(|_| r.random::<u8>()));
        return format!("fill {n} random bytes");
    }
    let len = b.len();
    match r.random_range(0..10) {
        0 => {
            let i = r.random_range(0..len);
            let bit = r.random_range(0..8);
            b[i] ^= 1 << bit;
            format!("flip bit {bit} of byte {i}")
        }
        1 => {
            let i = r.random_range(0..len);
            let v = [0u8, 0xff, 0x7f, 0x80, 1, r.random()][r.random_range(0..6)];
            b[i] = v;
            format!("set byte {i} to {v:#04x}")
        }
        2 => {
            let i = r.random_range(0..=len);
            let n = r.random_range(1..=16);
            let ins: Vec<u8> = (0..n).map(|_| r.random()).collect();
            b.splice(i..i, ins);
            format!("insert {n} random bytes at {i}")
        }
        3 => {
            let i = r.random_range(0..len);
            let n = r.random_range(1..=16.min(len - i));
            b.drain(i..i + n);
            format!("delete {n} bytes at {i}")
        }
        4 => {
            let n = r.random_range(0..len);
            b.truncate(n);
            format!("truncate to {n} bytes")
        }
        5 | 6 if !fields.is_empty() => {
            let at = fields[r.random_range(0..fields.len())];
            let v = extreme(r);
            set_u32(b, at, v);
            format!("set u32 field at {at} to {v:#x}")
        }
        5..=7 => {
            let at = if r.random_bool(0.5) {
                r.random_range(0..len) & !3
            } else {
                r.random_range(0..len)
            };
            let v = extreme(r);
            set_u32(b, at, v);
            format!("set u32 at {at} to {v:#x}")
        }
        8 => {
            // Copy a chunk over another place (repeated structure).
            let n = r.random_range(1..=64.min(len));
            let from = r.random_range(0..=len - n);
            let to = r.random_range(0..=len - n);
            b.copy_within(from..from + n, to);
            format!("copy {n} bytes from {from} to {to}")
        }
        _ => {
            // Duplicate a chunk (inserted).
            let n = r.random_range(1..=64.min(len));
            let from = r.random_range(0..=len - n);
            let to = r.random_range(0..=len);
            let chunk = b[from..from + n].to_vec();
            b.splice(to..to, chunk);
            format!("duplicate {n} bytes from {from} at {to}")
        }
    }
}

/// Raw JSON texts a value is replaced with: huge, negative, non-finite, wrong types.
fn raw_json(r: &mut StdRng) -> String {
    let depth = r.random_range(100..3000);
    match r.random_range(0..24) {
        0 => "1e308".into(),
        1 => "1e400".into(),
        2 => "-1".into(),
        3 => "-1e308".into(),
        4 => "18446744073709551615".into(),
        5 => "18446744073709551616".into(),
        6 => "4294967296".into(),
        7 => "4294967295".into(),
        8 => "2147483647".into(),
        9 => "-9223372036854775809".into(),
        10 => "NaN".into(),
        11 => "\"NaN\"".into(),
        12 => "\"Infinity\"".into(),
        13 => "-0".into(),
        14 => "1e-400".into(),
        15 => "null".into(),
        16 => "true".into(),
        17 => "\"\"".into(),
        18 => "{}".into(),
        19 => "[]".into(),
        20 => format!("{}0{}", "[".repeat(depth), "]".repeat(depth)),
        21 => format!("{}1{}", "{\"a\":".repeat(depth), "}".repeat(depth)),
        22 => format!("\"{}\"", "\\u0000x".repeat(r.random_range(1..50))),
        _ => "0.5".into(),
    }
}

/// Paths (keys and indices) of every node of a JSON value.
fn json_paths(v: &Value, here: &mut Vec<Value>, out: &mut Vec<Vec<Value>>) {
    out.push(here.clone());
    match v {
        Value::Object(m) => {
            for (k, c) in m {
                here.push(Value::String(k.clone()));
                json_paths(c, here, out);
                here.pop();
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                here.push(Value::from(i));
                json_paths(c, here, out);
                here.pop();
            }
        }
        _ => {}
    }
}

fn json_at<'a>(v: &'a mut Value, path: &[Value]) -> &'a mut Value {
    path.iter().fold(v, |v, p| match p {
        Value::String(k) => &mut v[k.as_str()],
        Value::Number(i) => &mut v[i.as_u64().unwrap() as usize],
        _ => unreachable!(),
    })
}

const RAW_MARK: &str = "@@btfgpu-raw@@";

/// One JSON-level mutation of `v`; a node replaced by raw text holds [`RAW_MARK`] and the
/// text is returned with the description.
fn json_mutation(r: &mut StdRng, v: &mut Value) -> (String, Option<String>) {
    let mut paths = Vec::new();
    json_paths(v, &mut Vec::new(), &mut paths);
    let path = paths[r.random_range(0..paths.len())].clone();
    let show = serde_json::to_string(&path).unwrap();
    match r.random_range(0..6) {
        0..=2 => {
            let raw = raw_json(r);
            *json_at(v, &path) = Value::String(RAW_MARK.into());
            let short: String = raw.chars().take(40).collect();
            (format!("replace {show} with {short}"), Some(raw))
        }
        3 => {
            // Remove a key or array element.
            if let Some((last, parent)) = path.split_last() {
                let p = json_at(v, parent);
                match (p, last) {
                    (Value::Object(m), Value::String(k)) => {
                        m.remove(k);
                    }
                    (Value::Array(a), Value::Number(i)) => {
                        a.remove(i.as_u64().unwrap() as usize);
                    }
                    _ => {}
                }
            }
            (format!("remove {show}"), None)
        }
        4 => {
            // Repeat an array's elements or add an unknown key.
            match json_at(v, &path) {
                Value::Array(a) if !a.is_empty() => {
                    let n = r.random_range(2..40);
                    let copy = a.clone();
                    for _ in 1..n {
                        a.extend(copy.iter().cloned());
                    }
                    (format!("repeat {show} x{n}"), None)
                }
                Value::Object(m) => {
                    m.insert("extra".into(), Value::from(r.random::<u32>()));
                    (format!("add key 'extra' to {show}"), None)
                }
                other => {
                    *other = Value::from(r.random::<i64>());
                    (format!("replace {show} with a random integer"), None)
                }
            }
        }
        _ => {
            // Small integer tweak of a number, or a string made a number.
            let n = json_at(v, &path);
            let new = match n.as_f64() {
                Some(x) => Value::from((x as i64).wrapping_add(r.random_range(-3..=3))),
                None => Value::from(r.random_range(0..8u64)),
            };
            *n = new;
            (format!("tweak {show}"), None)
        }
    }
}

fn json_text(v: &Value, raw: Option<&str>, pretty: bool) -> Vec<u8> {
    let mut s = if pretty {
        serde_json::to_string_pretty(v).unwrap()
    } else {
        serde_json::to_string(v).unwrap()
    };
    if let Some(raw) = raw {
        s = s.replacen(&format!("\"{RAW_MARK}\""), raw, 1);
    }
    s.into_bytes()
}

/// A safetensors file split into its JSON header and data.
fn split_safetensors(b: &[u8]) -> (Value, &[u8]) {
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    (header, &b[8 + n..])
}

/// Header mutations aimed at the basis: shapes, offsets, dtypes, metadata values.
fn basis_header_mutation(r: &mut StdRng, h: &mut Value) -> (String, Option<String>) {
    let names = ["Y", "U", "V", "sigma_Y", "sigma_U", "sigma_V"];
    let t = names[r.random_range(0..names.len())];
    match r.random_range(0..8) {
        0 => {
            // A shape with the same element count in another arrangement, or extremes.
            let shape = h[t]["shape"].clone();
            let n: u64 = shape
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_u64().unwrap())
                .product();
            let new = match r.random_range(0..6) {
                0 => serde_json::json!([n]),
                1 => serde_json::json!([1, n]),
                2 => serde_json::json!([n, 1]),
                3 => serde_json::json!([n, 1, 1]),
                4 => serde_json::json!([0, u64::MAX]),
                _ => serde_json::json!([u32::MAX, u32::MAX]),
            };
            let d = format!("shape of {t} {shape} -> {new}");
            h[t]["shape"] = new;
            (d, None)
        }
        1 => {
            let dt = [
                "F16", "BF16", "F64", "F32", "I8", "U8", "BOOL", "F8_E4M3", "I64",
            ][r.random_range(0..9)];
            h[t]["dtype"] = Value::from(dt);
            (format!("dtype of {t} -> {dt}"), None)
        }
        2 => {
            let which = r.random_range(0..2);
            let v = [0u64, 1, 7, u32::MAX as u64, u64::MAX, 1 << 40][r.random_range(0..6)];
            h[t]["data_offsets"][which] = Value::from(v);
            (format!("data_offsets[{which}] of {t} -> {v}"), None)
        }
        3 => {
            h.as_object_mut().unwrap().remove(t);
            (format!("remove tensor {t}"), None)
        }
        _ => {
            let keys = [
                "format",
                "version",
                "color_model",
                "views",
                "lights",
                "materials",
            ];
            let k = keys[r.random_range(0..keys.len())];
            let long = format!("[{}]", vec!["[0.5,0.25]"; r.random_range(1..300)].join(","));
            let deep = r.random_range(100..2000);
            let vals = [
                String::new(),
                "2".into(),
                "12".into(),
                "[]".into(),
                "[[NaN,0]]".into(),
                "[[1e400,0]]".into(),
                "[[0.1,0.2,0.3]]".into(),
                "[[0.1]]".into(),
                "[1,2]".into(),
                "[[-1e308,1e308]]".into(),
                long,
                format!("{}{}", "[".repeat(deep), "]".repeat(deep)),
                "[\"a\",3]".into(),
                "{}".into(),
            ];
            let v = vals[r.random_range(0..vals.len())].clone();
            let short: String = v.chars().take(40).collect();
            match r.random_range(0..4) {
                0 => {
                    h["__metadata__"].as_object_mut().unwrap().remove(k);
                    (format!("remove metadata {k}"), None)
                }
                _ => {
                    h["__metadata__"][k] = Value::String(v);
                    (format!("metadata {k} -> {short}"), None)
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Runner

struct Failure {
    report: String,
}

/// Per-format counts for the summary.
#[derive(Default)]
struct Stats {
    parsed: usize,
    largest: usize,
}

/// Parses `input` under tracking with `check` and records a failure for a panic or an
/// allocation above the bound.
#[allow(clippy::too_many_arguments)]
fn run_one(
    format: &str,
    seed: u64,
    index: usize,
    base: &str,
    ops: &[String],
    input: &[u8],
    check: &dyn Fn(&[u8]) -> bool,
    failures: &mut Vec<Failure>,
    stats: &mut Stats,
) {
    let (r, largest) = tracked(|| check(input));
    stats.largest = stats.largest.max(largest);
    let bound = alloc_bound(input.len());
    let problem = match r {
        Err(msg) => Some(format!("panicked: {msg}")),
        Ok(_) if largest > bound => Some(format!(
            "largest single allocation {largest} bytes > bound {bound} bytes"
        )),
        Ok(ok) => {
            stats.parsed += ok as usize;
            None
        }
    };
    if let Some(problem) = problem {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mutation-failures");
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join(format!("{format}-{seed:#x}-{index}.bin"));
        std::fs::write(&file, input).unwrap();
        failures.push(Failure {
            report: format!(
                "{format}: seed {seed:#x}, mutation {index} of base input '{base}' ({} bytes), ops [{}]: {problem}; input saved to {}",
                input.len(),
                ops.join("; "),
                file.display()
            ),
        });
    }
}

fn finish(format: &str, count: usize, stats: Stats, failures: Vec<Failure>) -> usize {
    eprintln!(
        "{format}: {count} mutated inputs, {} parsed, {} failures; largest single allocation {} bytes",
        stats.parsed,
        failures.len(),
        stats.largest
    );
    if !failures.is_empty() {
        let shown: Vec<&str> = failures
            .iter()
            .take(10)
            .map(|f| f.report.as_str())
            .collect();
        panic!(
            "{} of {count} mutated {format} inputs failed (replay with BTFGPU_MUTATION_SEED):\n{}",
            failures.len(),
            shown.join("\n")
        );
    }
    count
}

/// Parses a DFMF file; when it parses, its write-back parses and writes identically.
fn check_dfmf(b: &[u8]) -> bool {
    match FactorizedBtf::from_bytes(b, "mutated.btf") {
        Ok(btf) => {
            let mut out = Vec::new();
            btf.write_to(&mut out).unwrap();
            let again = FactorizedBtf::from_bytes(&out, "rewritten.btf").expect("rewrite parses");
            let mut out2 = Vec::new();
            again.write_to(&mut out2).unwrap();
            assert!(out2 == out, "rewrite of a parsed file is not stable");
            true
        }
        Err(e) => {
            // Errors render (and name the file).
            assert!(e.to_string().contains(".btf"));
            false
        }
    }
}

fn same_f64(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// Parses a basis; when it parses, `to_bytes` gives a file that parses to the same basis.
fn check_basis(b: &[u8]) -> bool {
    match Basis::from_bytes(b, "mutated.safetensors") {
        Ok(basis) => {
            let again = Basis::from_bytes(&basis.to_bytes(), "rewritten.safetensors")
                .expect("rewrite parses");
            assert_eq!(again.views, basis.views);
            assert_eq!(again.lights, basis.lights);
            assert_eq!(again.materials, basis.materials);
            for (x, y) in again.channels.iter().zip(&basis.channels) {
                assert_eq!(x.u.shape(), y.u.shape());
                assert_eq!(x.sigma.len(), y.sigma.len());
                assert!(x.sigma.iter().zip(&y.sigma).all(|(a, b)| same_f64(*a, *b)));
                for j in 0..x.u.ncols() {
                    for i in 0..x.u.nrows() {
                        assert!(same_f64(x.u[(i, j)], y.u[(i, j)]));
                    }
                }
            }
            true
        }
        Err(e) => {
            assert!(e.to_string().contains("mutated.safetensors"));
            false
        }
    }
}

/// Parses a manifest; when it parses, its JSON parses back to the same manifest.
fn check_manifest(b: &[u8]) -> bool {
    match Manifest::parse(b, "manifest.json") {
        Ok(m) => {
            let text = serde_json::to_vec(&m).unwrap();
            let again = Manifest::parse(&text, "rewritten.json").expect("rewrite parses");
            assert!(again.same_as(&m));
            true
        }
        Err(e) => {
            assert!(e.to_string().contains("manifest.json"));
            false
        }
    }
}

const DFMF_MUTATIONS: usize = 40_000;
const BASIS_MUTATIONS: usize = 15_000;
const MANIFEST_MUTATIONS: usize = 15_000;

fn mutate_dfmf(seed: u64) -> usize {
    let inputs = dfmf_inputs();
    let (mut failures, mut stats) = (Vec::new(), Stats::default());
    for i in 0..DFMF_MUTATIONS {
        let mut r = mutation_rng(seed, 1, i);
        let base = &inputs[r.random_range(0..inputs.len())];
        let mut b = base.bytes.clone();
        let mut ops = Vec::new();
        for _ in 0..r.random_range(1..=4) {
            if r.random_bool(0.1) {
                let at = base.scalar_bytes[r.random_range(0..base.scalar_bytes.len())];
                if at < b.len() {
                    let v = r.random_range(0..10u8);
                    b[at] = v;
                    ops.push(format!("scalar size byte at {at} -> {v}"));
                    continue;
                }
            }
            ops.push(byte_mutation(&mut r, &mut b, &base.u32_fields));
        }
        run_one(
            "dfmf",
            seed,
            i,
            &base.name,
            &ops,
            &b,
            &check_dfmf,
            &mut failures,
            &mut stats,
        );
    }
    finish("dfmf", DFMF_MUTATIONS, stats, failures)
}

fn mutate_basis(seed: u64) -> usize {
    let inputs = basis_inputs();
    let (mut failures, mut stats) = (Vec::new(), Stats::default());
    for i in 0..BASIS_MUTATIONS {
        let mut r = mutation_rng(seed, 2, i);
        let (name, bytes) = &inputs[r.random_range(0..inputs.len())];
        let mut ops = Vec::new();
        let mut b = if r.random_bool(0.6) {
            // Header-level: mutate the JSON header, keep the data, and (mostly) fix the
            // length prefix so the safetensors checks see the new header.
            let (mut h, data) = split_safetensors(bytes);
            let raw = if r.random_bool(0.5) {
                let (d, raw) = basis_header_mutation(&mut r, &mut h);
                ops.push(d);
                raw
            } else {
                let (d, raw) = json_mutation(&mut r, &mut h);
                ops.push(d);
                raw
            };
            let text = json_text(&h, raw.as_deref(), false);
            let n = if r.random_bool(0.85) {
                text.len() as u64
            } else {
                let v = [0u64, 1, u32::MAX as u64, u64::MAX, 100_000_001][r.random_range(0..5)];
                ops.push(format!("header length -> {v}"));
                v
            };
            let mut out = n.to_le_bytes().to_vec();
            out.extend_from_slice(&text);
            out.extend_from_slice(data);
            out
        } else {
            bytes.clone()
        };
        let header_len = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let fields = [0, 4, header_len.min(b.len())];
        for _ in 0..r.random_range(0..=3) {
            ops.push(byte_mutation(&mut r, &mut b, &fields));
        }
        run_one(
            "basis",
            seed,
            i,
            name,
            &ops,
            &b,
            &check_basis,
            &mut failures,
            &mut stats,
        );
    }
    finish("basis", BASIS_MUTATIONS, stats, failures)
}

fn mutate_manifest(seed: u64) -> usize {
    mutate_json(
        "manifest",
        seed,
        3,
        MANIFEST_MUTATIONS,
        &manifest_inputs(),
        &["\"width\":9,", "\"format\":\"x\",", "\"images\":[],"],
        &check_manifest,
    )
}

/// JSON-level (70%) and byte-level mutations of a JSON format's valid `inputs`; `dups`
/// are keys inserted at the start now and then (a duplicate key).
fn mutate_json(
    format: &str,
    seed: u64,
    format_id: u64,
    count: usize,
    inputs: &[(String, Vec<u8>)],
    dups: &[&str],
    check: &dyn Fn(&[u8]) -> bool,
) -> usize {
    let (mut failures, mut stats) = (Vec::new(), Stats::default());
    for i in 0..count {
        let mut r = mutation_rng(seed, format_id, i);
        let (name, bytes) = &inputs[r.random_range(0..inputs.len())];
        let mut ops = Vec::new();
        let mut b = if r.random_bool(0.7) {
            let mut v: Value = serde_json::from_slice(bytes).unwrap();
            let mut raw = None;
            for _ in 0..r.random_range(1..=2) {
                let (d, rw) = json_mutation(&mut r, &mut v);
                ops.push(d);
                if rw.is_some() {
                    // One raw replacement per input (the mark is replaced once).
                    raw = rw;
                    break;
                }
            }
            let mut text = json_text(&v, raw.as_deref(), r.random_bool(0.5));
            if r.random_bool(0.1) {
                let key = dups[r.random_range(0..dups.len())];
                text.splice(1..1, key.bytes());
                ops.push(format!("insert {key} at the start"));
            }
            text
        } else {
            bytes.clone()
        };
        for _ in 0..r.random_range(0..=2) {
            ops.push(byte_mutation(&mut r, &mut b, &[]));
        }
        run_one(
            format,
            seed,
            i,
            name,
            &ops,
            &b,
            check,
            &mut failures,
            &mut stats,
        );
    }
    finish(format, count, stats, failures)
}

/// The committed seed files of a fuzz target (`fuzz/corpus/TARGET/*.json`): the valid
/// inputs of the plan, sidecar and Ward description readers, made by the test suite's
/// own runs (`tests/design.rs`, `tests/scale_out.rs`, `tests/fit_ward.rs`).
fn corpus_inputs(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz")
        .join("corpus")
        .join(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    out.sort();
    assert!(out.len() >= 2, "{}: seed files", dir.display());
    out
}

/// Parses a capture plan; when it parses, its JSON parses back to as many images.
fn check_plan(b: &[u8]) -> bool {
    match btfgpu::design::Design::parse(b, "plan.json") {
        Ok(d) => {
            let text = serde_json::to_vec(&d).unwrap();
            let again =
                btfgpu::design::Design::parse(&text, "rewritten.json").expect("rewrite parses");
            assert_eq!(again.images.len(), d.images.len());
            true
        }
        Err(e) => {
            assert!(e.to_string().contains("plan.json"), "{e}");
            false
        }
    }
}

/// Reads a sidecar as `merge` and `compare` do; a curve read holds plausible values.
fn check_sidecar(b: &[u8]) -> bool {
    let tile = btfgpu::reconstruct::tile::check_tile_sidecar(b, Path::new("t.btf"));
    if let Err(e) = &tile {
        assert!(e.to_string().contains("t.btf"), "{e}");
    }
    let curve = btfgpu::reconstruct::curve_from_sidecar(b, Path::new("t.btf.json"));
    match &curve {
        Ok(Ok(choice)) => {
            let ok = |x: f64| x.is_nan() || (0.0..=btfgpu::limits::MAX_CURVE_VALUE).contains(&x);
            for c in &choice.curves {
                assert!(c.points.iter().all(|p| ok(p.lambda) && ok(p.error)));
            }
        }
        Ok(Err(_)) => {}
        Err(e) => assert!(e.to_string().contains("t.btf.json"), "{e}"),
    }
    tile.is_ok() || matches!(curve, Ok(Ok(_)))
}

/// Parses a Ward description; when it parses, its JSON parses back to the same model.
fn check_ward(b: &[u8]) -> bool {
    use btfgpu::fit::file::parse_description;
    match parse_description(b, "ward.json") {
        Ok((d, model)) => {
            let text = serde_json::to_vec(&d).unwrap();
            let (_, again) = parse_description(&text, "rewritten.json").expect("rewrite parses");
            assert_eq!(again, model);
            true
        }
        Err(e) => {
            assert!(e.to_string().contains("ward.json"), "{e}");
            false
        }
    }
}

const JSON_READER_MUTATIONS: usize = 5_000;

/// The plan, sidecar and Ward description readers (issue 19), 5,000 mutations each.
fn mutate_other_json(seed: u64) -> usize {
    mutate_json(
        "plan",
        seed,
        4,
        JSON_READER_MUTATIONS,
        &corpus_inputs("plan_reader"),
        &["\"images\":[],", "\"format\":\"x\",", "\"version\":2,"],
        &check_plan,
    ) + mutate_json(
        "sidecar",
        seed,
        5,
        JSON_READER_MUTATIONS,
        &corpus_inputs("sidecar_reader"),
        &["\"tile\":null,", "\"format\":\"x\",", "\"lambda\":{},"],
        &check_sidecar,
    ) + mutate_json(
        "ward description",
        seed,
        6,
        JSON_READER_MUTATIONS,
        &corpus_inputs("ward_description"),
        &["\"width\":9,", "\"format\":\"x\",", "\"files\":{},"],
        &check_ward,
    )
}

/// Every mutated input parses or fails cleanly, with no allocation above the bound.
#[test]
fn mutated_inputs_never_panic_or_allocate_unbounded() {
    let seed = seed();
    // The formats in turn on this thread: the allocation tracking is per thread.
    let total =
        mutate_dfmf(seed) + mutate_basis(seed) + mutate_manifest(seed) + mutate_other_json(seed);
    assert!(total >= MIN_MUTATIONS, "{total} mutations");
}

/// The tracking sees an oversized allocation (the test would catch a parser that trusts
/// a count).
#[test]
fn tracking_sees_a_large_allocation() {
    let (r, largest) = tracked(|| vec![0u8; alloc_bound(100) + 1].len());
    assert_eq!(r.unwrap(), alloc_bound(100) + 1);
    assert!(largest > alloc_bound(100));
    let (r, _) = tracked(|| -> usize { panic!("caught") });
    assert_eq!(r.unwrap_err(), "caught");
}

/// Writes the fuzz targets' seed corpus (`fuzz/corpus/*`) from the valid inputs above.
#[test]
#[ignore = "writes fuzz/corpus; run with --ignored write_fuzz_corpus"]
fn write_fuzz_corpus() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz")
        .join("corpus");
    let write = |target: &str, files: Vec<(String, Vec<u8>)>| {
        let dir = root.join(target);
        if dir.exists() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in files {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
    };
    write(
        "dfmf_reader",
        dfmf_inputs()
            .into_iter()
            .map(|i| (i.name, i.bytes))
            .collect(),
    );
    write("basis_reader", basis_inputs());
    write("manifest_reader", manifest_inputs());
}

/// A zero-width file may declare a height of u32::MAX (it has no texels): it parses and
/// writes back at once. (The reader used to walk u32::MAX / 2 empty rows to flip them,
/// and the writer u32::MAX, about a minute each.)
#[test]
fn zero_width_file_with_huge_height_is_quick() {
    let mut btf = small_btf(4, Scalar::F32, true, None, 3, 7);
    btf.width = 0;
    btf.height = 1;
    for ch in &mut btf.channels {
        ch.sxv.clear();
    }
    let mut b = Vec::new();
    btf.write_to(&mut b).unwrap();
    let (fields, _) = dfmf_field_offsets(&btf, b.len());
    // Without `R`: width and height are the two fields before components and color model,
    // which the three channels' (C, rows, cols) follow.
    let height_at = fields[fields.len() - 9 - 3];
    assert_eq!(b[height_at..height_at + 4], 1u32.to_le_bytes());
    set_u32(&mut b, height_at, u32::MAX);
    let t = std::time::Instant::now();
    let back = FactorizedBtf::from_bytes(&b, "tall.btf").unwrap();
    assert_eq!((back.width, back.height), (0, u32::MAX as usize));
    let mut out = Vec::new();
    back.write_to(&mut out).unwrap();
    assert_eq!(out, b);
    assert!(t.elapsed().as_secs() < 10, "took {:?}", t.elapsed());
}
