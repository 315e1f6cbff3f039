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

/// One bar per stage for a `progress(stage, done, total)` callback: a new stage name
/// clears the bar and starts the next one.
pub struct StagedBar {
    pb: ProgressBar,
    stage: String,
}

impl StagedBar {
    /// No stage yet.
    pub fn new() -> Self {
        Self {
            pb: bar(0, ""),
            stage: String::new(),
        }
    }

    /// Shows `done` of `total` in stage `stage`.
    pub fn update(&mut self, stage: &str, done: usize, total: usize) {
        if stage != self.stage {
            self.pb.finish_and_clear();
            self.pb = bar(total as u64, stage);
            self.stage = stage.to_string();
        }
        self.pb.set_length(total as u64);
        self.pb.set_position(done as u64);
    }

    /// Clears the bar.
    pub fn finish(self) {
        self.pb.finish_and_clear();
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
