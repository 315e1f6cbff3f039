//! Seeded inputs shared by the benchmark harness and the unit tests: random values, a
//! random basis on the UBO2014 directions and a scanner preset's image layout. Kept apart
//! from `bench` so that tests of lower modules (`solve`) need not import the harness.

use faer::Mat;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::basis::{Basis, BasisChannel};
use crate::capture::device::Device;
use crate::capture::{CaptureError, Entry};
use crate::directions::DirectionSet;

pub(crate) fn rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed)
}

/// `n` values in [-0.5, 0.5), in parallel chunks with their own seeded generators.
pub(crate) fn random_values(n: usize, seed: u64) -> Vec<f64> {
    let mut v = vec![0.0; n];
    v.par_chunks_mut(1 << 16).enumerate().for_each(|(i, c)| {
        let mut r = rng(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        for x in c {
            *x = r.random::<f64>() - 0.5;
        }
    });
    v
}

/// The device's Y and color sample counts and its image kinds.
pub(crate) fn device_layout(name: &str) -> Result<Vec<Entry>, CaptureError> {
    let device = Device::by_name_or_file(name)?;
    Ok(device
        .configurations()
        .into_iter()
        .enumerate()
        .map(|(i, c)| c.entry(format!("img-{i:05}.exr")))
        .collect())
}

/// A random basis on the UBO2014 directions.
pub(crate) fn random_basis(rank: usize) -> Basis {
    let set = DirectionSet::ubo2014();
    let rows = set.len() * set.len();
    let channels = [0u64, 1, 2].map(|c| BasisChannel {
        u: Mat::from_fn(rows, rank, {
            let v = random_values(rows * rank, 100 + c);
            move |i, j| v[i * rank + j]
        }),
        sigma: vec![1.0; rank],
        mean: None,
    });
    Basis {
        views: set.clone(),
        lights: set,
        channels,
        materials: vec!["random".into()],
        residual: None,
    }
}
