//! The dense layout of a capture: whether its images are exactly one per view-light pair
//! of a direction set (what `compress` needs), and the pair of each image.

use super::*;

/// The view set, light set and row order of a dense capture.
#[derive(Clone, Debug)]
pub struct DenseLayout {
    /// Distinct views in order of first appearance.
    pub views: DirectionSet,
    /// Distinct lights in order of first appearance.
    pub lights: DirectionSet,
    /// Image index of row `view * lights + light`.
    pub image_of_row: Vec<usize>,
}

/// Directions closer than this (degrees) are the same direction.
const SAME_DIRECTION_DEG: f64 = 1e-6;

fn key(a: Direction) -> (i64, i64) {
    let (theta, phi) = a.to_degrees();
    let q = |x: f64| (x / SAME_DIRECTION_DEG).round() as i64;
    // The pole has one direction whatever its azimuth.
    if theta.abs() < SAME_DIRECTION_DEG {
        return (0, 0);
    }
    (q(theta), q(phi.rem_euclid(360.0)))
}

impl DenseLayout {
    /// Finds the distinct views and lights and checks that every pair is present exactly
    /// once.
    pub fn of(capture: &Capture) -> Result<Self, CaptureError> {
        let p = capture.dir.join(MANIFEST).display().to_string();
        let mut views: Vec<Direction> = Vec::new();
        let mut lights: Vec<Direction> = Vec::new();
        let mut view_index = HashMap::new();
        let mut light_index = HashMap::new();
        let mut pairs = Vec::with_capacity(capture.len());
        for e in &capture.manifest.images {
            let v = *view_index.entry(key(e.view)).or_insert_with(|| {
                views.push(e.view);
                views.len() - 1
            });
            let l = *light_index.entry(key(e.light)).or_insert_with(|| {
                lights.push(e.light);
                lights.len() - 1
            });
            pairs.push((v, l));
        }
        let nl = lights.len();
        let mut image_of_row = vec![usize::MAX; views.len() * nl];
        for (i, &(v, l)) in pairs.iter().enumerate() {
            let row = v * nl + l;
            if image_of_row[row] != usize::MAX {
                let e = &capture.manifest.images[image_of_row[row]];
                return Err(CaptureError::NotDense {
                    path: p,
                    message: format!(
                        "images '{}' and '{}' have the same view and light",
                        e.file, capture.manifest.images[i].file
                    ),
                });
            }
            image_of_row[row] = i;
        }
        if let Some(row) = image_of_row.iter().position(|&i| i == usize::MAX) {
            let missing = image_of_row.iter().filter(|&&i| i == usize::MAX).count();
            let (v, l) = (views[row / nl].to_degrees(), lights[row % nl].to_degrees());
            return Err(CaptureError::NotDense {
                path: p,
                message: format!(
                    "{missing} of {} view-light pairs are missing, e.g. view ({}, {}) with light ({}, {})",
                    image_of_row.len(),
                    v.0,
                    v.1,
                    l.0,
                    l.1
                ),
            });
        }
        Ok(Self {
            views: DirectionSet::new(views),
            lights: DirectionSet::new(lights),
            image_of_row,
        })
    }
}
