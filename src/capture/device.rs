//! Scanner descriptions: cameras, LEDs (mono or rgb) and turntable angles, as JSON files
//! (`assets/devices/*.json`, built in as `tac7-45` and `tac7-30`). A device's
//! configurations are every (turntable angle, camera, LED) triple, with the turntable
//! applied so that directions are in the sample's frame.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{CaptureError, Kind};
use crate::directions::Direction;

/// The `format` value of device files.
pub(crate) const DEVICE_FORMAT: &str = "btfgpu-device";

/// An LED.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Led {
    /// Zenith, degrees.
    pub theta: f64,
    /// Azimuth, degrees (device frame).
    pub phi: f64,
    /// Monochrome (luminance images) or color (RGB images).
    pub kind: Kind,
}

/// A scanner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Device {
    /// Always `btfgpu-device`.
    pub format: String,
    /// Always 1.
    pub version: u32,
    /// Short name.
    pub name: String,
    /// What the layout is.
    #[serde(default)]
    pub description: String,
    /// Camera directions, device frame (degrees in the file).
    #[serde(with = "crate::directions::degrees::list")]
    pub cameras: Vec<Direction>,
    /// LEDs.
    pub lights: Vec<Led>,
    /// Turntable angles, degrees.
    pub turntable: Vec<f64>,
}

/// One image a device takes: directions in the sample's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Configuration {
    /// View direction.
    pub view: Direction,
    /// Light direction.
    pub light: Direction,
    /// Image kind (the LED's).
    pub kind: Kind,
}

impl Configuration {
    /// The manifest entry of an image taken in this configuration, stored as `file`.
    pub fn entry(&self, file: String) -> super::Entry {
        super::Entry {
            file,
            kind: self.kind,
            view: self.view,
            light: self.light,
            mask: None,
        }
    }
}

impl Device {
    /// A built-in preset: `tac7-45` or `tac7-30`.
    pub fn preset(name: &str) -> Option<Device> {
        let text = match name {
            "tac7-45" => include_str!("../../assets/devices/tac7-45.json"),
            "tac7-30" => include_str!("../../assets/devices/tac7-30.json"),
            _ => return None,
        };
        Some(serde_json::from_str(text).expect("built-in device parses"))
    }

    /// A preset name or a device JSON file.
    pub fn by_name_or_file(name: &str) -> Result<Device, CaptureError> {
        if let Some(d) = Self::preset(name) {
            return Ok(d);
        }
        let path = Path::new(name);
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| CaptureError::Device {
            name: p.clone(),
            message: format!(
                "not a device preset (tac7-30, tac7-45) and not a readable device file: {}",
                crate::output::io_message(&e)
            ),
        })?;
        let d: Device = serde_json::from_str(&text).map_err(|e| CaptureError::Device {
            name: p.clone(),
            message: format!("not a device file ({DEVICE_FORMAT}): {e}"),
        })?;
        if d.format != DEVICE_FORMAT || d.version != 1 {
            return Err(CaptureError::Device {
                name: p,
                message: format!("not a {DEVICE_FORMAT} version 1 file"),
            });
        }
        for a in d
            .cameras
            .iter()
            .copied()
            .map(|c| c.to_degrees())
            .chain(d.lights.iter().map(|l| (l.theta, l.phi)))
        {
            if !(0.0..=90.0 + 1e-9).contains(&a.0) || !a.1.is_finite() {
                return Err(CaptureError::Device {
                    name: p,
                    message: format!(
                        "direction ({}, {}) is not in the upper hemisphere",
                        a.0, a.1
                    ),
                });
            }
        }
        if d.cameras.is_empty() || d.lights.is_empty() {
            return Err(CaptureError::Device {
                name: p,
                message: format!(
                    "the device has {} cameras and {} lights; a capture needs at least one of each",
                    d.cameras.len(),
                    d.lights.len()
                ),
            });
        }
        if d.turntable.is_empty() {
            return Err(CaptureError::Device {
                name: p,
                message: "the device has no turntable angles (give [0] for a fixed sample)".into(),
            });
        }
        Ok(d)
    }

    /// Every (turntable, camera, LED) configuration, turntable applied.
    pub fn configurations(&self) -> Vec<Configuration> {
        let mut out =
            Vec::with_capacity(self.turntable.len() * self.cameras.len() * self.lights.len());
        for &r in &self.turntable {
            let r = r.to_radians();
            for cam in &self.cameras {
                for led in &self.lights {
                    out.push(Configuration {
                        view: cam.rotated_by_turntable(r),
                        light: Direction::from_degrees(led.theta, led.phi).rotated_by_turntable(r),
                        kind: led.kind,
                    });
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preset_counts_are_exact() {
        for (name, mono, rgb) in [("tac7-45", 480, 80), ("tac7-30", 672, 112)] {
            let c = Device::preset(name).unwrap().configurations();
            assert_eq!(
                c.iter().filter(|c| c.kind == Kind::Mono).count(),
                mono,
                "{name}"
            );
            assert_eq!(
                c.iter().filter(|c| c.kind == Kind::Rgb).count(),
                rgb,
                "{name}"
            );
        }
    }
}
