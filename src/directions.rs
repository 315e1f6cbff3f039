//! Direction sets: the hemispherical sampling of views and lights.
//!
//! A direction is `(theta, phi)` in radians, theta the zenith angle and phi the azimuth,
//! with unit vector `(cos phi sin theta, sin phi sin theta, cos theta)` (`docs/directions.md#angles-and-unit-vectors`). A
//! [`DirectionSet`] is plain data: the built-in UBO2014 (151) and UBO2003 (81) sets, or a
//! set read from a JSON file (a list of `[theta_deg, phi_deg]` pairs). This module also
//! owns the turntable rotation of device directions and nearest-direction lookup by angular
//! distance. [`interpolate`] owns the weights that blend neighbouring directions.

pub mod interpolate;

pub use interpolate::{Interpolator, SamplingRule, Weights};

use std::path::Path;

use glam::DVec3;
use thiserror::Error;

/// Largest angle (degrees) between a direction and the stored direction it is mapped to,
/// wherever btfgpu maps one set onto another (a capture onto a basis, a device onto a
/// `.btf`): beyond it the stored set does not cover the direction.
pub const MAX_MAPPING_DEGREES: f64 = 10.0;

/// A direction on the hemisphere, in radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Direction {
    /// Zenith angle (0 = surface normal).
    pub theta: f64,
    /// Azimuth.
    pub phi: f64,
}

impl Direction {
    /// A direction from angles in radians.
    pub fn new(theta: f64, phi: f64) -> Self {
        Self { theta, phi }
    }

    /// A direction from angles in degrees.
    pub fn from_degrees(theta: f64, phi: f64) -> Self {
        Self::new(theta.to_radians(), phi.to_radians())
    }

    /// `(theta, phi)` in degrees.
    pub fn to_degrees(self) -> (f64, f64) {
        (self.theta.to_degrees(), self.phi.to_degrees())
    }

    /// The unit vector `(cos phi sin theta, sin phi sin theta, cos theta)`.
    pub fn to_vec(self) -> DVec3 {
        let (st, ct) = self.theta.sin_cos();
        let (sp, cp) = self.phi.sin_cos();
        DVec3::new(cp * st, sp * st, ct)
    }

    /// The direction of a (not necessarily normalised, non-zero) vector; phi in `[0, 2 pi)`.
    pub fn from_vec(v: DVec3) -> Self {
        let v = v.normalize();
        let theta = v.z.clamp(-1.0, 1.0).acos();
        let mut phi = v.y.atan2(v.x);
        if phi < 0.0 {
            phi += std::f64::consts::TAU;
        }
        if theta < 1e-12 {
            phi = 0.0;
        }
        Self { theta, phi }
    }

    /// The device direction as seen by a sample on a turntable rotated by `angle` radians:
    /// azimuth `a` becomes `a - angle` (`docs/directions.md#turntable-rule`), normalised to `[0, 2 pi)`.
    pub(crate) fn rotated_by_turntable(self, angle: f64) -> Self {
        let phi = (self.phi - angle).rem_euclid(std::f64::consts::TAU);
        Self {
            theta: self.theta,
            phi,
        }
    }

    /// Angle between two directions, in radians.
    pub fn angle_to(self, other: Direction) -> f64 {
        let d = self.to_vec().dot(other.to_vec()).clamp(-1.0, 1.0);
        // acos is ill-conditioned near 1; atan2 of |cross| and dot is not.
        let c = self.to_vec().cross(other.to_vec()).length();
        c.atan2(d)
    }
}

/// Serde for a [`Direction`] as `{"theta": degrees, "phi": degrees}`, the form of capture
/// manifests and device files (`#[serde(with = "crate::directions::degrees")]`).
pub mod degrees {
    use super::Direction;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// The on-disk form.
    #[derive(Serialize, Deserialize)]
    struct Degrees {
        theta: f64,
        phi: f64,
    }

    /// Writes `d` in degrees.
    pub(crate) fn serialize<S: Serializer>(d: &Direction, s: S) -> Result<S::Ok, S::Error> {
        let (theta, phi) = d.to_degrees();
        Degrees { theta, phi }.serialize(s)
    }

    /// Reads degrees into a direction.
    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Direction, D::Error> {
        let x = Degrees::deserialize(d)?;
        Ok(Direction::from_degrees(x.theta, x.phi))
    }

    /// The same for a list of directions.
    pub mod list {
        use super::{Degrees, Direction};
        use serde::{Deserialize, Deserializer, Serialize, Serializer};

        /// Writes the list in degrees.
        pub(crate) fn serialize<S: Serializer>(v: &[Direction], s: S) -> Result<S::Ok, S::Error> {
            v.iter()
                .map(|d| {
                    let (theta, phi) = d.to_degrees();
                    Degrees { theta, phi }
                })
                .collect::<Vec<_>>()
                .serialize(s)
        }

        /// Reads a list in degrees.
        pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
            d: D,
        ) -> Result<Vec<Direction>, D::Error> {
            Ok(Vec::<Degrees>::deserialize(d)?
                .into_iter()
                .map(|x| Direction::from_degrees(x.theta, x.phi))
                .collect())
        }
    }
}

/// Errors reading or building a direction set.
#[derive(Debug, Error)]
pub enum DirectionsError {
    /// The file could not be read.
    #[error("cannot read direction file '{path}'")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The file is not a JSON list of `[theta_deg, phi_deg]` pairs.
    #[error("direction file '{path}' is not a JSON list of [theta_deg, phi_deg] pairs: {message}")]
    Parse { path: String, message: String },
    /// An entry is outside the upper hemisphere or not finite.
    #[error(
        "direction {index} ({theta_deg}, {phi_deg}) in '{path}' is not in the upper hemisphere"
    )]
    OutOfHemisphere {
        path: String,
        index: usize,
        theta_deg: f64,
        phi_deg: f64,
    },
    /// The set is empty.
    #[error("direction set '{path}' is empty")]
    Empty { path: String },
}

/// An ordered list of directions (a BTF's views or lights).
#[derive(Clone, Debug, PartialEq)]
pub struct DirectionSet {
    dirs: Vec<Direction>,
    vecs: Vec<DVec3>,
}

/// Rings of the UBO2014 sampling: (zenith degrees, azimuth count, azimuth offset degrees).
pub(crate) const UBO2014_RINGS: [(f64, usize, f64); 10] = [
    (0.0, 1, 0.0),
    (11.0, 6, 15.0),
    (23.5, 12, 0.0),
    (30.0, 12, 15.0),
    (37.5, 12, 0.0),
    (45.0, 18, 0.0),
    (52.5, 18, 7.5),
    (60.0, 24, 0.0),
    (67.5, 24, 7.5),
    (75.0, 24, 0.0),
];

/// Rings of the UBO2003 sampling (81 directions; ring layout unverified, `docs/directions.md#ubo2003-rings`).
pub(crate) const UBO2003_RINGS: [(f64, usize, f64); 6] = [
    (0.0, 1, 0.0),
    (15.0, 6, 0.0),
    (30.0, 12, 0.0),
    (45.0, 18, 0.0),
    (60.0, 20, 0.0),
    (75.0, 24, 0.0),
];

impl DirectionSet {
    /// `[theta, phi]` radian pairs (as basis files store them).
    pub fn to_pairs(&self) -> Vec<[f64; 2]> {
        self.dirs.iter().map(|d| [d.theta, d.phi]).collect()
    }

    /// A set from `[theta, phi]` radian pairs.
    pub fn from_pairs(pairs: &[[f64; 2]]) -> Self {
        Self::new(pairs.iter().map(|a| Direction::new(a[0], a[1])).collect())
    }

    /// A set from directions in radians.
    pub fn new(dirs: Vec<Direction>) -> Self {
        let vecs = dirs.iter().map(|d| d.to_vec()).collect();
        Self { dirs, vecs }
    }

    /// A set from rings of (zenith degrees, azimuth count, azimuth offset degrees), listed
    /// from the pole outwards, azimuths evenly spaced within a ring.
    pub(crate) fn from_rings(rings: &[(f64, usize, f64)]) -> Self {
        let mut dirs = Vec::new();
        for &(zenith, count, offset) in rings {
            for i in 0..count {
                let phi = offset + 360.0 * i as f64 / count as f64;
                dirs.push(Direction::from_degrees(zenith, phi));
            }
        }
        Self::new(dirs)
    }

    /// The 151 directions of the Bonn UBO2014 database.
    pub fn ubo2014() -> Self {
        Self::from_rings(&UBO2014_RINGS)
    }

    /// The 81 directions of the older UBO2003 database.
    pub fn ubo2003() -> Self {
        Self::from_rings(&UBO2003_RINGS)
    }

    /// `ubo2014`, `ubo2003`, or the path of a JSON file of `[theta_deg, phi_deg]` pairs.
    pub fn by_name_or_file(name: &str) -> Result<Self, DirectionsError> {
        match name {
            "ubo2014" => Ok(Self::ubo2014()),
            "ubo2003" => Ok(Self::ubo2003()),
            path => Self::read_json(Path::new(path)),
        }
    }

    /// Reads a JSON list of `[theta_deg, phi_deg]` pairs.
    pub(crate) fn read_json(path: &Path) -> Result<Self, DirectionsError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| DirectionsError::Io {
            path: p.clone(),
            source,
        })?;
        let pairs: Vec<[f64; 2]> =
            serde_json::from_str(&text).map_err(|e| DirectionsError::Parse {
                path: p.clone(),
                message: e.to_string(),
            })?;
        if pairs.is_empty() {
            return Err(DirectionsError::Empty { path: p });
        }
        let mut dirs = Vec::with_capacity(pairs.len());
        for (index, [t, ph]) in pairs.into_iter().enumerate() {
            let d = Direction::from_degrees(t, ph);
            if !(0.0..=90.0).contains(&t) || !ph.is_finite() {
                return Err(DirectionsError::OutOfHemisphere {
                    path: p,
                    index,
                    theta_deg: t,
                    phi_deg: ph,
                });
            }
            dirs.push(d);
        }
        Ok(Self::new(dirs))
    }

    /// Number of directions.
    pub fn len(&self) -> usize {
        self.dirs.len()
    }

    /// True when the set has no directions.
    pub fn is_empty(&self) -> bool {
        self.dirs.is_empty()
    }

    /// Direction `i`.
    pub fn get(&self, i: usize) -> Direction {
        self.dirs[i]
    }

    /// All directions in order.
    pub fn as_slice(&self) -> &[Direction] {
        &self.dirs
    }

    /// Index of the direction nearest to `d` by angular distance, and that distance
    /// (radians). Ties go to the lower index. `None` for an empty set.
    pub fn nearest(&self, d: Direction) -> Option<(usize, f64)> {
        let v = d.to_vec();
        let mut best: Option<(usize, f64)> = None;
        for (i, w) in self.vecs.iter().enumerate() {
            let angle = v.cross(*w).length().atan2(v.dot(*w));
            if best.is_none_or(|(_, b)| angle < b) {
                best = Some((i, angle));
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ubo2014_has_151_directions_in_rings() {
        let s = DirectionSet::ubo2014();
        assert_eq!(s.len(), 151);
        assert_eq!(s.get(0), Direction::from_degrees(0.0, 0.0));
        let (t, p) = s.get(1).to_degrees();
        assert!((t - 11.0).abs() < 1e-12 && (p - 15.0).abs() < 1e-12);
        let (t, _) = s.get(150).to_degrees();
        assert!((t - 75.0).abs() < 1e-12);
        assert_eq!(DirectionSet::ubo2003().len(), 81);
    }

    #[test]
    fn vector_round_trip() {
        for d in DirectionSet::ubo2014().as_slice() {
            let back = Direction::from_vec(d.to_vec());
            assert!(back.angle_to(*d) < 1e-12);
            if d.theta > 0.0 {
                assert!((back.phi - d.phi.rem_euclid(std::f64::consts::TAU)).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn turntable_rotation_subtracts_azimuth() {
        let d = Direction::from_degrees(45.0, 30.0).rotated_by_turntable(90f64.to_radians());
        let (t, p) = d.to_degrees();
        assert!((t - 45.0).abs() < 1e-12);
        assert!((p - 300.0).abs() < 1e-9, "{p}");
    }

    #[test]
    fn nearest_finds_each_member_and_perturbed_members() {
        let s = DirectionSet::ubo2014();
        for (i, d) in s.as_slice().iter().enumerate() {
            assert_eq!(s.nearest(*d).unwrap().0, i);
            let pert = Direction::new(d.theta + 0.3f64.to_radians(), d.phi + 0.4f64.to_radians());
            assert_eq!(s.nearest(pert).unwrap().0, i);
        }
    }
}
