//! The `btfgpu` binary: parses the command line and hands it to [`btfgpu::cli`].

use clap::Parser;

fn main() {
    let cli = btfgpu::cli::Cli::parse();
    if let Err(e) = btfgpu::cli::run(cli) {
        eprintln!("btfgpu: {e:#}");
        std::process::exit(1);
    }
}
