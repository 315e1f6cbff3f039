//! The `btfgpu` binary: parses the command line ([`cli`]) and runs one library call per
//! command. Exit status: 0 on success, 1 on an error (printed as `btfgpu: <chain>`), 2 on
//! a malformed command line (clap), 130 on an interrupt, after removing every partial
//! output.

mod cli;

use clap::Parser;

fn main() {
    // On Ctrl-C (or SIGTERM) the process exits without running destructors: remove the
    // temporary outputs in progress first, so nothing half-written is left.
    let _ = ctrlc::set_handler(|| btfgpu::output::remove_partials_and_exit(130));
    let args = cli::Cli::parse();
    if let Err(e) = cli::run(args) {
        eprintln!("btfgpu: {e:#}");
        std::process::exit(1);
    }
}
