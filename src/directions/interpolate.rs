//! Interpolation weights between the directions of a set: a direction that falls between
//! stored directions becomes a weighted combination of its neighbours.
//!
//! Three rules (`docs/directions.md#interpolation`):
//! - [`SamplingRule::Nearest`]: the nearest stored direction, weight 1.
//! - [`SamplingRule::Interpolated`] (barycentric): the hemisphere's directions are projected to the disk
//!   by the azimuthal equidistant map `(theta cos phi, theta sin phi)` (the rings of a
//!   measured set become concentric circles), Delaunay-triangulated there, and a direction
//!   gets the barycentric weights of its projection in the triangle that holds it. Beyond
//!   the outermost ring (outside the triangulation's hull) it gets the weights of the
//!   nearest point on the hull, a linear blend of two neighbours.
//! - [`SamplingRule::InverseDistance`]: the `k` nearest directions by angle, weighted by
//!   `1 / angle^2`.
//!
//! Every rule returns weights that are non-negative and sum to 1, and a direction that is
//! (to within [`SNAP_RADIANS`]) a stored one gets that one alone, so sampling at stored
//! directions is the same under every rule.

use glam::DVec2;

use super::{Direction, DirectionSet};

/// Directions closer than this (radians, about 0.0006 degrees) to a stored one are that
/// one: well above the rounding of directions stored as f32 radians (DFMF files, and so
/// bases learned from them; about 5e-7 at 2 pi) and far below any measurement's accuracy.
pub const SNAP_RADIANS: f64 = 1e-5;

/// Weights below this are dropped (and the rest renormalised).
const DROP_WEIGHT: f64 = 1e-12;

/// How a direction between stored ones is mapped onto them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SamplingRule {
    /// The nearest stored direction (the paper's mapping).
    Nearest,
    /// Interpolated between the stored directions: barycentric weights on the
    /// triangulated hemisphere (`interpolated` on the command line and in files; files
    /// written before the rename say `barycentric`, which still reads).
    #[default]
    #[serde(alias = "barycentric")]
    Interpolated,
    /// Inverse squared angular distance over the `k` nearest.
    InverseDistance {
        /// Neighbours blended.
        k: usize,
    },
}

impl SamplingRule {
    /// Short name (`nearest`, `interpolated`, `idw-K`), as the command line and the
    /// reconstruct sidecar spell it.
    pub fn name(self) -> String {
        match self {
            SamplingRule::Nearest => "nearest".into(),
            SamplingRule::Interpolated => "interpolated".into(),
            SamplingRule::InverseDistance { k } => format!("idw-{k}"),
        }
    }
}

/// Weights of stored directions: `(index, weight)`, weights summing to 1.
pub type Weights = Vec<(usize, f64)>;

/// Computes interpolation weights over one direction set (built once per set: the
/// triangulation is precomputed).
#[derive(Clone, Debug)]
pub struct Interpolator {
    set: DirectionSet,
    rule: SamplingRule,
    points: Vec<DVec2>,
    triangles: Vec<[usize; 3]>,
    hull: Vec<usize>,
}

/// The azimuthal equidistant projection `(theta cos phi, theta sin phi)` that the
/// barycentric rule triangulates in.
pub(crate) fn project(d: Direction) -> DVec2 {
    DVec2::new(d.theta * d.phi.cos(), d.theta * d.phi.sin())
}

impl Interpolator {
    /// An interpolator over `set` with `rule`. A set whose projected directions are all
    /// collinear (fewer than three, say) has no triangulation: the barycentric rule then
    /// falls back to blending the nearest two.
    pub fn new(set: &DirectionSet, rule: SamplingRule) -> Self {
        let points: Vec<DVec2> = set.as_slice().iter().map(|&d| project(d)).collect();
        let (mut triangles, mut hull) = (Vec::new(), Vec::new());
        if rule == SamplingRule::Interpolated && points.len() >= 3 {
            let pts: Vec<delaunator::Point> = points
                .iter()
                .map(|p| delaunator::Point { x: p.x, y: p.y })
                .collect();
            let t = delaunator::triangulate(&pts);
            triangles = t
                .triangles
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            hull = t.hull;
        }
        Self {
            set: set.clone(),
            rule,
            points,
            triangles,
            hull,
        }
    }

    /// The rule.
    pub fn rule(&self) -> SamplingRule {
        self.rule
    }

    /// The set's directions in the projection (`project`), in set order.
    pub fn points(&self) -> &[DVec2] {
        &self.points
    }

    /// The Delaunay triangles of the projected directions (indices into the set), in the
    /// order [`Interpolator::weights`] searches them; empty unless the rule is barycentric
    /// and the set has a triangulation.
    pub(crate) fn triangles(&self) -> &[[usize; 3]] {
        &self.triangles
    }

    /// The triangulation's convex hull, counter-clockwise (indices into the set); a
    /// direction outside it gets the weights of the nearest point on one of its edges.
    pub(crate) fn hull(&self) -> &[usize] {
        &self.hull
    }

    /// The weights of direction `d`. Empty only for an empty set.
    pub fn weights(&self, d: Direction) -> Weights {
        let Some((nearest, dist)) = self.set.nearest(d) else {
            return Vec::new();
        };
        if dist <= SNAP_RADIANS || self.set.len() == 1 {
            return vec![(nearest, 1.0)];
        }
        let w = match self.rule {
            SamplingRule::Nearest => vec![(nearest, 1.0)],
            SamplingRule::InverseDistance { k } => self.inverse_distance(d, k.max(1)),
            SamplingRule::Interpolated => self
                .barycentric(project(d))
                .unwrap_or_else(|| self.inverse_distance(d, 2)),
        };
        normalise(w)
    }

    fn inverse_distance(&self, d: Direction, k: usize) -> Weights {
        let v = d.to_vec();
        let mut by_angle: Vec<(usize, f64)> = self
            .set
            .as_slice()
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let w = s.to_vec();
                (i, v.cross(w).length().atan2(v.dot(w)))
            })
            .collect();
        by_angle.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        by_angle
            .into_iter()
            .take(k)
            .map(|(i, a)| (i, 1.0 / (a * a).max(SNAP_RADIANS * SNAP_RADIANS)))
            .collect()
    }

    fn barycentric(&self, p: DVec2) -> Option<Weights> {
        if self.triangles.is_empty() {
            return None;
        }
        let eps = 1e-12;
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.points[i]);
            let det = (b - a).perp_dot(c - a);
            if det.abs() < 1e-18 {
                continue;
            }
            let wb = (p - a).perp_dot(c - a) / det;
            let wc = (b - a).perp_dot(p - a) / det;
            let wa = 1.0 - wb - wc;
            if wa >= -eps && wb >= -eps && wc >= -eps {
                return Some(vec![
                    (t[0], wa.max(0.0)),
                    (t[1], wb.max(0.0)),
                    (t[2], wc.max(0.0)),
                ]);
            }
        }
        // Outside the hull: the nearest point on its boundary.
        let mut best: Option<(f64, Weights)> = None;
        for i in 0..self.hull.len() {
            let (ia, ib) = (self.hull[i], self.hull[(i + 1) % self.hull.len()]);
            let (a, b) = (self.points[ia], self.points[ib]);
            let ab = b - a;
            let s = if ab.length_squared() > 0.0 {
                ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let dist = (a + ab * s - p).length_squared();
            if best.as_ref().is_none_or(|(d, _)| dist < *d) {
                best = Some((dist, vec![(ia, 1.0 - s), (ib, s)]));
            }
        }
        best.map(|(_, w)| w)
    }
}

fn normalise(w: Weights) -> Weights {
    let mut w: Weights = w.into_iter().filter(|&(_, x)| x > DROP_WEIGHT).collect();
    let sum: f64 = w.iter().map(|&(_, x)| x).sum();
    if w.is_empty() || sum.is_nan() || sum <= 0.0 {
        return w;
    }
    for (_, x) in &mut w {
        *x /= sum;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules() -> [SamplingRule; 3] {
        [
            SamplingRule::Nearest,
            SamplingRule::Interpolated,
            SamplingRule::InverseDistance { k: 4 },
        ]
    }

    #[test]
    fn stored_directions_get_themselves() {
        let set = DirectionSet::ubo2014();
        for rule in rules() {
            let ip = Interpolator::new(&set, rule);
            for (i, &d) in set.as_slice().iter().enumerate() {
                assert_eq!(ip.weights(d), vec![(i, 1.0)], "{rule:?} at {i}");
            }
        }
    }

    #[test]
    fn weights_are_a_partition_of_unity_that_reproduces_the_projection() {
        let set = DirectionSet::ubo2014();
        let ip = Interpolator::new(&set, SamplingRule::Interpolated);
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..500 {
            // Inside the outermost ring (75 degrees): the weights reproduce the point.
            let d = Direction::from_degrees(74.0 * next(), 360.0 * next());
            let w = ip.weights(d);
            assert!(!w.is_empty() && w.len() <= 3);
            let sum: f64 = w.iter().map(|x| x.1).sum();
            assert!((sum - 1.0).abs() < 1e-12);
            assert!(w.iter().all(|x| x.1 > 0.0));
            let p: DVec2 = w.iter().map(|&(i, x)| project(set.get(i)) * x).sum();
            assert!((p - project(d)).length() < 1e-9, "{d:?}: {p:?}");
        }
        // Beyond it: a blend of two hull neighbours of the outermost ring.
        let w = ip.weights(Direction::from_degrees(80.0, 7.0));
        assert_eq!(w.len(), 2);
        for &(i, _) in &w {
            assert_eq!(set.get(i).to_degrees().0.round(), 75.0);
        }
    }

    #[test]
    fn inverse_distance_prefers_the_nearer() {
        let set = DirectionSet::ubo2014();
        let ip = Interpolator::new(&set, SamplingRule::InverseDistance { k: 3 });
        let d = Direction::from_degrees(1.0, 0.0);
        let w = ip.weights(d);
        assert_eq!(w.len(), 3);
        let (top, _) = w
            .iter()
            .copied()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert_eq!(top, set.nearest(d).unwrap().0);
        let sum: f64 = w.iter().map(|x| x.1).sum();
        assert!((sum - 1.0).abs() < 1e-12);
    }
}
