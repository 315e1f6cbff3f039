//! Every fixed bound on a size a user can ask for, and the memory and disk checks that
//! run before anything is allocated or written.
//!
//! A command checks its sizes here first, with the numbers in the message, so that no
//! input reaches an allocation, a loop or a file it cannot finish. The bounds, and what
//! each one guards:
//!
//! | bound | value | guards |
//! |---|---|---|
//! | [`MAX_TEXELS`] | 2^30 texels per image | capture manifests, simulated captures: sizes derived from it stay in `usize` |
//! | [`MAX_IMAGES`] | 100,000 | images a manifest or a capture plan may list (4x every UBO2014 view-light pair; a TAC7 capture has 784) |
//! | [`MAX_MATERIAL_SIDE`] | 16384 | width and height of a synthetic material JSON (its tables are also checked against memory) |
//! | [`MAX_WARD_SIDE`] | 32768 | width and height of a Ward description (`fit-ward` folders) |
//! | [`MAX_CHANNELS`] | 64 | channels a `.btf` may declare (the readers use 3; spectral files have more) |
//! | [`MAX_WORKING_RANK`] | 4096 | `compress` components, oversampling, rows per block (each step eigendecomposes a Gram of `k + b` squared) |
//! | [`MAX_CANDIDATES`] | 10^6 | `design` candidates (turntable angles x cameras x LEDs; a row of `S U` each) |
//! | [`MAX_FIGURE_PIXELS`] | 2 x 10^8 | `compare` and other figures (about 600 MB of RGB) |
//! | [`MAX_CURVE_VALUE`], [`MAX_CURVE_POINTS`] | 1e100, 10^5 | lambda curves read back from sidecars and curve files (log axes stay bounded) |
//! | [`MAX_LAMBDA`] | 1e150 | a given lambda (its square must stay finite in f64) |
//! | [`MAX_KERNEL_ACCUMULATORS`], [`MAX_KERNEL_UNROLL`] | 128, 64 | `--kernel` names (no endless shader compiles) |
//! | [`MAX_BENCH_SIDE`], [`MAX_BENCH_RANK`], [`MAX_BENCH_RUNS`] | 8192, 4096, 1000 | `bench` shapes and repetitions |
//! | [`MAX_DEMO_MATERIALS`], [`MAX_DEMO_SIZE`], [`MAX_DEMO_COMPONENTS`] | 256, 1024, 256 | `demo` sizes |
//!
//! Beneath the fixed bounds, [`check_memory`] and [`check_disk`] compare a job's estimate
//! with what this machine has (Linux `MemAvailable`, POSIX `df`), so that a legal size that
//! cannot fit here is refused with both numbers instead of aborting in an allocator.

use std::path::Path;

/// Most texels per image a manifest may declare (32768 x 32768): far above any scanner,
/// small enough that sizes derived from it cannot overflow.
pub const MAX_TEXELS: usize = 1 << 30;

/// Most images a capture manifest or a capture plan may list: four times the 22,801
/// view-light pairs of the densest database (UBO2014), 127 times a TAC7 capture.
pub const MAX_IMAGES: usize = 100_000;

/// Largest width or height of a synthetic material description.
pub const MAX_MATERIAL_SIDE: usize = 1 << 14;

/// Largest width or height of a Ward description accepted on load.
pub const MAX_WARD_SIDE: usize = 1 << 15;

/// Most channels a `.btf` file may declare (the readers support 3; spectral files have
/// more).
pub const MAX_CHANNELS: u32 = 64;

/// Most components, oversampling or rows per block a compression takes: each step
/// eigendecomposes a Gram matrix of `k + b` squared.
pub const MAX_WORKING_RANK: usize = 4096;

/// Most candidates (turntable angles x cameras x LEDs) a design weighs: the greedy
/// selection keeps a row of `S U` per candidate and channel.
pub const MAX_CANDIDATES: usize = 1_000_000;

/// Most pixels a figure may have (about 200 megapixels, 600 MB of RGB).
pub const MAX_FIGURE_PIXELS: u64 = 200_000_000;

/// Largest lambda or error a curve file may hold.
pub const MAX_CURVE_VALUE: f64 = 1e100;

/// Most points the curves of one file may hold (a reconstruction writes about 80).
pub const MAX_CURVE_POINTS: usize = 100_000;

/// Largest lambda accepted: lambda^2 is added to the normal equations in f64, and beyond
/// 1e150 it overflows to infinity.
pub const MAX_LAMBDA: f64 = 1e150;

/// Most vec4 accumulators per invocation of a parsed kernel (rows x vec4 columns): the
/// default register tile has 128 (32 x 4).
pub const MAX_KERNEL_ACCUMULATORS: u64 = 128;

/// Most unrolled samples (register kernels) or staged samples (`bk`, the tiled kernel)
/// of a parsed kernel.
pub const MAX_KERNEL_UNROLL: u64 = 64;

/// Most timed runs per benchmark measurement.
pub const MAX_BENCH_RUNS: usize = 1000;

/// Most texels per side of a benchmark shape.
pub const MAX_BENCH_SIDE: usize = 8192;

/// Most basis rank (and materials, components) of a benchmark shape.
pub const MAX_BENCH_RANK: usize = 4096;

/// Most materials in the demo's class: what 2 cores and a few GiB run in hours, not
/// what aborts.
pub const MAX_DEMO_MATERIALS: usize = 256;

/// Most texels per side of the demo's materials.
pub const MAX_DEMO_SIZE: usize = 1024;

/// Most components (and basis rank) per channel of the demo.
pub const MAX_DEMO_COMPONENTS: usize = 256;

/// A size over its fixed bound.
#[derive(Debug, thiserror::Error)]
#[error("{name} {value} is more than {max}{why}")]
pub struct OverBound {
    /// The size, as the user named it (a flag, or what it counts).
    pub name: String,
    /// What was asked.
    pub value: String,
    /// The bound.
    pub max: String,
    /// Why, with a leading separator (or empty).
    pub why: String,
}

/// `value` against the bound `max`; `name` is what the user set (a flag with its
/// meaning), `why` an optional reason or remedy.
pub(crate) fn at_most<T: PartialOrd + std::fmt::Display>(
    name: &str,
    value: T,
    max: T,
    why: &str,
) -> Result<(), OverBound> {
    if value > max {
        Err(OverBound {
            name: name.to_string(),
            value: value.to_string(),
            max: max.to_string(),
            why: if why.is_empty() {
                String::new()
            } else {
                format!(": {why}")
            },
        })
    } else {
        Ok(())
    }
}

/// Memory the system can still give this process (Linux `MemAvailable`), if known.
pub(crate) fn available_memory_bytes() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// A job too large for this machine, found before anything was allocated.
#[derive(Debug, thiserror::Error)]
#[error("{what} needs about {need:.1} GiB of {kind}, but only {have:.1} GiB are available; ask for less (a smaller size, count or rank)")]
pub struct TooLarge {
    /// The job.
    pub what: String,
    /// `memory` or `disk`.
    pub kind: &'static str,
    /// GiB needed (estimate).
    pub need: f64,
    /// GiB available.
    pub have: f64,
}

fn gib(b: u64) -> f64 {
    b as f64 / (1u64 << 30) as f64
}

/// Refuses a job whose estimated memory exceeds what the system has available.
pub fn check_memory(what: &str, bytes: u64) -> Result<(), TooLarge> {
    match available_memory_bytes() {
        Some(have) if bytes > have => Err(TooLarge {
            what: what.to_string(),
            kind: "memory",
            need: gib(bytes),
            have: gib(have),
        }),
        _ => Ok(()),
    }
}

/// Free space (bytes) of the file system holding `dir`, if known (`std` has no
/// `statvfs`, so this asks POSIX `df -Pk`).
pub(crate) fn available_disk_bytes(dir: &Path) -> Option<u64> {
    let out = std::process::Command::new("df")
        .arg("-Pk")
        .arg(dir)
        .output()
        .ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    let line = text.lines().nth(1)?;
    let kib: u64 = line.split_whitespace().nth(3)?.parse().ok()?;
    Some(kib * 1024)
}

/// Refuses a job whose output would not fit the disk holding `dir`.
pub fn check_disk(what: &str, dir: &Path, bytes: u64) -> Result<(), TooLarge> {
    let probe = if dir.exists() {
        dir
    } else {
        dir.parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
    };
    match available_disk_bytes(probe) {
        Some(have) if bytes > have => Err(TooLarge {
            what: what.to_string(),
            kind: "disk space",
            need: gib(bytes),
            have: gib(have),
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The size checks refuse what cannot fit, with the numbers.
    #[test]
    fn memory_and_disk_checks_refuse_what_cannot_fit() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("x.btf");
        assert!(check_disk("a test file", &out, 1).is_ok());
        let e = check_disk("a test file", &out, u64::MAX / 2)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("a test file") && e.contains("disk space") && e.contains("GiB"),
            "{e}"
        );
        assert!(check_memory("a test", 1).is_ok());
        let e = check_memory("a test", u64::MAX / 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a test") && e.contains("memory"), "{e}");
    }

    /// A bound refuses the next value up and takes the bound itself, naming both.
    #[test]
    fn at_most_names_the_size_and_the_bound() {
        assert!(at_most("--runs", MAX_BENCH_RUNS, MAX_BENCH_RUNS, "").is_ok());
        let e = at_most("--runs", MAX_BENCH_RUNS + 1, MAX_BENCH_RUNS, "")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--runs 1001 is more than 1000");
        let e = at_most("lambda", 2e150, MAX_LAMBDA, "its square must stay finite")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("lambda ") && e.ends_with(": its square must stay finite"),
            "{e}"
        );
    }
}
