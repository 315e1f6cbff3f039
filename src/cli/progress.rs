//! Progress bars (indicatif) and the `--verbose` resource report.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` steps labelled `what`.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:40}}] {{pos}}/{{len}} {{per_sec}} eta {{eta}} {{msg}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb
}

/// A `progress(done, total)` callback that drives `pb` (its length follows `total`).
pub fn follow(pb: &ProgressBar) -> impl FnMut(usize, usize) + '_ {
    move |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    }
}

/// Prints elapsed time and peak memory (`--verbose`).
pub fn report_resources(start: std::time::Instant) {
    let peak = btfgpu::peak_memory_bytes()
        .map(|b| format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64))
        .unwrap_or_else(|| "unknown".into());
    eprintln!(
        "time {:.2} s, peak memory {peak}",
        start.elapsed().as_secs_f64()
    );
}
