//! The viewer's text overlay: lines of text rasterized on the CPU with plotters (the
//! library's own dependency) in DejaVu Sans from `assets/fonts/` (no system fonts), as a
//! coverage image the composite pass blends over the frame.

use plotters::prelude::*;

/// The font the overlay draws with (Bitstream Vera license, `assets/fonts/LICENSE`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "btfgpu-viewer";

/// Pixels per text line.
pub const LINE: u32 = 20;
/// Overlay width in pixels.
pub const WIDTH: u32 = 1040;

fn register() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// The overlay height for `lines` lines.
pub fn height(lines: usize) -> u32 {
    LINE * lines as u32 + 8
}

/// RGBA8 pixels (`WIDTH` x `height(lines.len())`, coverage in every channel) of the
/// lines, white on black.
pub fn rasterize(lines: &[String]) -> Vec<u8> {
    register();
    let (w, h) = (WIDTH, height(lines.len()));
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        let style: TextStyle = (FAMILY, 15).into_font().color(&WHITE);
        for (i, line) in lines.iter().enumerate() {
            // A failed glyph leaves the line blank; the viewer goes on.
            let _ = root.draw_text(line, &style, (8, 4 + LINE as i32 * i as i32));
        }
        let _ = root.present();
    }
    rgb.chunks_exact(3)
        .flat_map(|p| {
            let c = p[0].max(p[1]).max(p[2]);
            [c, c, c, 255]
        })
        .collect()
}
