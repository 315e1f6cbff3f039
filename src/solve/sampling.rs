//! Which basis rows and which capture image each sample of each channel uses
//! ([`SampleMap`]), the per-image weights ([`Weighting`]) and what the fit shrinks toward
//! ([`Prior`]).

use super::*;

/// Which basis rows and which capture image each sample of each channel uses.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleMap {
    /// Per channel (Y, U, V): the basis row nearest to each sample's directions.
    pub rows: [Vec<usize>; 3],
    /// Per channel: the capture image of each sample.
    pub images: [Vec<usize>; 3],
    /// Per image: (nearest basis view, nearest basis light).
    pub pairs: Vec<(usize, usize)>,
    /// Per image: the basis rows it samples and their weights (one row of weight 1 under
    /// nearest sampling; the product of the view and light weights otherwise), so its row
    /// of `SU` is `sum_j w_j U[row_j]`.
    pub taps: Vec<Weights>,
    /// How capture directions were mapped onto the basis directions.
    pub rule: SamplingRule,
    /// Largest distance from a capture direction to its nearest basis direction over all
    /// images, degrees.
    pub max_distance_deg: f64,
    /// Per image: its weight in the least-squares fit (1 for every image unless
    /// [`SampleMap::weigh`] set them).
    pub image_weights: Vec<f64>,
    /// The rule that set [`SampleMap::image_weights`].
    pub weighting: Weighting,
    /// What the fit shrinks the coefficients toward ([`SampleMap::set_prior`]).
    pub prior: Prior,
    /// Per channel, the prior mean `m` (k) under [`Prior::Mean`]; `None` under
    /// [`Prior::Zero`].
    pub prior_mean: Option<[Vec<f64>; 3]>,
    /// The weight `kappa` of the tap anchors (0: none; [`SampleMap::spread_gram`],
    /// `docs/method.md#tap-anchors`).
    pub anchor: f64,
}

/// What the per-texel fit shrinks the coefficients toward
/// (`docs/method.md#class-mean-prior`).
///
/// The paper's fit is `min |W^1/2 (A c - b)|^2 + lambda^2 |c|^2`: with little data a
/// coefficient goes to zero, which in the color model is `log Y = 0` (`Y = 1`, far brighter
/// than most materials at most directions) and zero chroma. The class-mean prior
/// minimises `|W^1/2 (A c - b)|^2 + lambda^2 |c - m|^2` with `m` the training texels'
/// mean coefficients (the MAP estimate under a Gaussian prior centred there). Its
/// solution is `c = M b + (m - M A m)` with the same shared `M`: one constant vector per
/// channel, added after the multiply, and `m` itself where a texel has no valid sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Prior {
    /// Toward zero (the paper's fit).
    #[default]
    Zero,
    /// Toward the class mean stored in the basis.
    Mean,
    /// Toward the capture's own per-texel carrier fit, with a residual basis
    /// (`basis --residual`): the carrier model of [`crate::residual`], whose residual
    /// solve is a [`Prior::Zero`] fit on the residual basis.
    Carrier,
}

impl Prior {
    /// Every prior.
    pub const ALL: [Prior; 3] = [Prior::Zero, Prior::Mean, Prior::Carrier];

    /// The name on the command line and in the sidecar.
    pub fn name(self) -> &'static str {
        match self {
            Prior::Zero => "zero",
            Prior::Mean => "mean",
            Prior::Carrier => "carrier",
        }
    }

    /// The prior of a name ([`Prior::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// How the capture's samples are weighted in the per-texel least-squares fit.
///
/// The fit runs in the color model's domain (log Y, U/Y, V/Y), where a sample's error
/// means the same relative error at every brightness. Two facts argue against treating
/// every sample alike there: shot noise makes the variance of log Y about `1 / (photons
/// Y)`, so dark images (grazing light, back-lit) are far noisier than bright ones; and a
/// relative error costs in linear units (how an image is judged) in proportion to `Y`.
/// A weight per image (the same for every texel, so the inverse stays shared) from the
/// image's mean linear luminance `Ybar` over the sample rows, relative to the median
/// image's:
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Weighting {
    /// Every sample alike (the paper's fit).
    #[default]
    Uniform,
    /// `Ybar / median`: inverse shot-noise variance.
    Luminance,
    /// `(Ybar / median)^2`: the first-order linear-domain error.
    LuminanceSquared,
}

impl Weighting {
    /// Every rule.
    pub const ALL: [Weighting; 3] = [
        Weighting::Uniform,
        Weighting::Luminance,
        Weighting::LuminanceSquared,
    ];

    /// The name on the command line and in the sidecar.
    pub fn name(self) -> &'static str {
        match self {
            Weighting::Uniform => "uniform",
            Weighting::Luminance => "luminance",
            Weighting::LuminanceSquared => "luminance2",
        }
    }

    /// The rule of a name ([`Weighting::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|w| w.name() == name)
    }

    fn power(self) -> i32 {
        match self {
            Weighting::Uniform => 0,
            Weighting::Luminance => 1,
            Weighting::LuminanceSquared => 2,
        }
    }
}

/// The bounds of an image weight relative to the median image's.
pub const WEIGHT_RANGE: (f64, f64) = (1e-3, 1e3);

impl SampleMap {
    /// Maps every capture image to the nearest basis view and light (the paper's
    /// sampling).
    pub fn new(entries: &[Entry], basis: &Basis) -> Result<Self, SolveError> {
        Self::with_rule(entries, basis, SamplingRule::Nearest)
    }

    /// Maps every capture image onto the basis directions with `rule`: the view and the
    /// light each get interpolation weights over the basis's views and lights
    /// ([`crate::directions::interpolate`]), and the image samples the product rows. An
    /// image farther than [`MAX_MAPPING_DEGREES`] from every basis view or light is an
    /// error under every rule.
    pub fn with_rule(
        entries: &[Entry],
        basis: &Basis,
        rule: SamplingRule,
    ) -> Result<Self, SolveError> {
        let (views, lights) = (&basis.views, &basis.lights);
        if views.is_empty() || lights.is_empty() {
            return Err(SolveError::EmptyBasis {
                views: views.len(),
                lights: lights.len(),
            });
        }
        let nl = lights.len();
        let (view_ip, light_ip) = (
            Interpolator::new(views, rule),
            Interpolator::new(lights, rule),
        );
        let mut s = SampleMap {
            rows: [Vec::new(), Vec::new(), Vec::new()],
            images: [Vec::new(), Vec::new(), Vec::new()],
            pairs: Vec::with_capacity(entries.len()),
            taps: Vec::with_capacity(entries.len()),
            rule,
            max_distance_deg: 0.0,
            image_weights: vec![1.0; entries.len()],
            weighting: Weighting::Uniform,
            prior: Prior::Zero,
            prior_mean: None,
            anchor: 0.0,
        };
        for (i, e) in entries.iter().enumerate() {
            let mut idx = [0usize; 2];
            for (slot, (what, angles, dirs)) in
                [("view", e.view, &views), ("light", e.light, &lights)]
                    .into_iter()
                    .enumerate()
            {
                let (j, dist) = dirs.nearest(angles).ok_or(SolveError::EmptyBasis {
                    views: views.len(),
                    lights: lights.len(),
                })?;
                let deg = dist.to_degrees();
                if deg > MAX_MAPPING_DEGREES {
                    return Err(SolveError::Unmatched {
                        index: i,
                        file: e.file.clone(),
                        what,
                        theta: angles.to_degrees().0,
                        phi: angles.to_degrees().1,
                        distance: deg,
                    });
                }
                s.max_distance_deg = s.max_distance_deg.max(deg);
                idx[slot] = j;
            }
            let row = idx[0] * nl + idx[1];
            let mut taps = Vec::new();
            for (v, wv) in view_ip.weights(e.view) {
                for &(l, wl) in &light_ip.weights(e.light) {
                    taps.push((v * nl + l, wv * wl));
                }
            }
            s.taps.push(taps);
            s.pairs.push((idx[0], idx[1]));
            s.rows[0].push(row);
            s.images[0].push(i);
            if e.kind == Kind::Rgb {
                for c in 1..3 {
                    s.rows[c].push(row);
                    s.images[c].push(i);
                }
            }
        }
        Ok(s)
    }

    /// Number of samples of channel `c`.
    pub fn len(&self, c: usize) -> usize {
        self.rows[c].len()
    }

    /// The weight of sample `s` of channel `c` (its image's).
    pub fn weight(&self, c: usize, s: usize) -> f64 {
        self.image_weights[self.images[c][s]]
    }

    /// Sets the image weights of `rule` from `stack` (the capture's sample rows, the same
    /// for every tile of a capture): each image's mean linear luminance over the texels
    /// where it is valid, relative to the median image's, to the rule's power, bounded by
    /// [`WEIGHT_RANGE`]; an image with no valid texel, or every image under
    /// [`Weighting::Uniform`], weighs 1.
    pub fn weigh(&mut self, stack: &Stack, rule: Weighting) {
        self.weighting = rule;
        let n = self.image_weights.len();
        if rule == Weighting::Uniform || stack.images.len() != n {
            self.image_weights = vec![1.0; n];
            return;
        }
        let mean_y: Vec<Option<f64>> = (0..n)
            .map(|i| {
                let (mut sum, mut count) = (0.0, 0usize);
                for t in 0..stack.texels {
                    if let Some(e) = encoded(stack, i, 0, t) {
                        sum += (e.exp() - crate::color::EPS).max(0.0);
                        count += 1;
                    }
                }
                (count > 0).then(|| sum / count as f64)
            })
            .collect();
        let mut known: Vec<f64> = mean_y.iter().flatten().copied().collect();
        known.sort_by(f64::total_cmp);
        let median = known.get(known.len() / 2).copied().unwrap_or(0.0);
        self.image_weights = mean_y
            .iter()
            .map(|y| match y {
                Some(y) if median > 0.0 => (y / median)
                    .powi(rule.power())
                    .clamp(WEIGHT_RANGE.0, WEIGHT_RANGE.1),
                _ => 1.0,
            })
            .collect();
    }

    /// The shared inverse of channel `c` over its samples `samples` (all when `None`):
    /// `M = ((SU)^T W SU + lambda^2 I)^-1 (SU)^T W` with `W` the samples' weights, so
    /// the coefficients are `M b` (f64, Cholesky; `shared_inverse` of the weighted
    /// design, its columns scaled back).
    pub fn inverse(
        &self,
        basis_u: MatRef<'_, f64>,
        c: usize,
        samples: Option<&[usize]>,
        lambda: f64,
    ) -> Result<Mat<f64>, SolveError> {
        self.inverse_and_shift(basis_u, c, samples, lambda)
            .map(|(m, _)| m)
    }

    /// [`SampleMap::inverse`] and, under the class-mean prior, the constant `m - M A m`
    /// (k) the prior adds to the coefficients `M b` over the same samples (`None` under
    /// the zero prior); the design `A` is built once for both.
    pub(crate) fn inverse_and_shift(
        &self,
        basis_u: MatRef<'_, f64>,
        c: usize,
        samples: Option<&[usize]>,
        lambda: f64,
    ) -> Result<(Mat<f64>, Option<Vec<f64>>), SolveError> {
        let all: Vec<usize>;
        let samples = match samples {
            Some(s) => s,
            None => {
                all = (0..self.len(c)).collect();
                &all
            }
        };
        let root: Vec<f64> = samples.iter().map(|&s| self.weight(c, s).sqrt()).collect();
        let weighted = root.iter().any(|&r| r != 1.0);
        let mut su = self.design(basis_u, c, samples);
        // The prior's value at each sample, `A m`, from the unweighted design.
        let mean = self.prior_mean.as_ref().map(|m| &m[c]);
        let am = mean.map(|m| mat_vec(su.as_ref(), m));
        if weighted {
            for (i, r) in root.iter().enumerate() {
                for j in 0..su.ncols() {
                    su[(i, j)] *= r;
                }
            }
        }
        let spread = (self.anchor > 0.0).then(|| self.spread_gram(basis_u, c, samples));
        let mut m = shared_inverse_with(
            su.as_ref(),
            spread.as_ref().map(|p| p.as_ref()),
            lambda,
            crate::basis::CHANNEL_NAMES[c],
        )?;
        if weighted {
            for (i, r) in root.iter().enumerate() {
                for j in 0..m.nrows() {
                    m[(j, i)] *= r;
                }
            }
        }
        let shift = mean.zip(am).map(|(mean, am)| {
            let mam = mat_vec(m.as_ref(), &am);
            mean.iter().zip(mam).map(|(x, y)| x - y).collect()
        });
        Ok((m, shift))
    }

    /// Sets the prior: under [`Prior::Mean`] the basis's class mean, an error when the
    /// basis has none.
    pub fn set_prior(&mut self, basis: &Basis, prior: Prior) -> Result<(), SolveError> {
        self.prior_mean = match prior {
            Prior::Zero => None,
            // The carrier model solves its residual as a zero-prior fit
            // (`crate::residual::reconstruct_carrier`); the solver never sees it.
            Prior::Carrier => return Err(SolveError::CarrierPrior),
            Prior::Mean => {
                let means: Option<Vec<Vec<f64>>> =
                    basis.channels.iter().map(|c| c.mean.clone()).collect();
                let means = means.ok_or(SolveError::NoClassMean)?;
                Some(means.try_into().expect("three channels"))
            }
        };
        self.prior = prior;
        Ok(())
    }

    /// The tap anchors' term of the normal equations for channel `c` over its samples
    /// `samples`: under interpolated sampling a sample constrains only the blend
    /// `a_s = sum_j w_j u_j` of its rows, so the fit may split it between them as it
    /// likes (an outer ring high, the inner one low). Anchoring each tap row to the
    /// sample's value as well, with weight `epsilon w_s w_j`, adds to the normal
    /// equations `epsilon sum_s w_s sum_j w_j (u_j - a_s)^T (u_j - a_s)` (the taps'
    /// spread around their blend; the anchors' right-hand side is `epsilon A^T W b`, a
    /// multiple of the data's own) and, after dividing by `1 + epsilon`,
    /// `P = kappa sum_s ...` with `kappa = epsilon / (1 + epsilon)` in `[0, 1)`
    /// ([`SampleMap::anchor`]). Zero under nearest sampling (one tap per sample).
    pub fn spread_gram(&self, basis_u: MatRef<'_, f64>, c: usize, samples: &[usize]) -> Mat<f64> {
        let k = basis_u.ncols();
        let kappa = self.anchor;
        let taps: usize = samples
            .iter()
            .map(|&s| self.taps[self.images[c][s]].len())
            .sum();
        // Row i of the design is sample i's blend a_s.
        let blend = self.design(basis_u, c, samples);
        let mut g = Mat::<f64>::zeros(taps, k);
        let mut r = 0;
        for (i, &s) in samples.iter().enumerate() {
            let ws = self.weight(c, s);
            for &(row, w) in &self.taps[self.images[c][s]] {
                let scale = (kappa * ws * w).sqrt();
                for j in 0..k {
                    g[(r, j)] = scale * (basis_u[(row, j)] - blend[(i, j)]);
                }
                r += 1;
            }
        }
        gram(g.as_ref(), g.as_ref())
    }

    /// `SU` of channel `c` restricted to its samples `samples` (indices into the
    /// channel's samples): row `i` is `sum_j w_j U[row_j]` over the taps of sample
    /// `samples[i]`'s image.
    pub fn design(&self, basis_u: MatRef<'_, f64>, c: usize, samples: &[usize]) -> Mat<f64> {
        let k = basis_u.ncols();
        let mut su = Mat::<f64>::zeros(samples.len(), k);
        for (i, &s) in samples.iter().enumerate() {
            for &(row, w) in &self.taps[self.images[c][s]] {
                for j in 0..k {
                    su[(i, j)] += w * basis_u[(row, j)];
                }
            }
        }
        su
    }

    /// `SU` of channel `c` over all its samples.
    pub(crate) fn design_all(&self, basis_u: MatRef<'_, f64>, c: usize) -> Mat<f64> {
        let all: Vec<usize> = (0..self.len(c)).collect();
        self.design(basis_u, c, &all)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::directions::DirectionSet;

    /// A basis built by hand with no views (or no lights) is refused, not a panic.
    #[test]
    fn empty_basis_directions_are_an_error() {
        let entries = crate::fixtures::device_layout("tac7-30").unwrap();
        for (no_views, no_lights) in [(true, false), (false, true), (true, true)] {
            let mut basis = crate::fixtures::random_basis(4);
            if no_views {
                basis.views = DirectionSet::new(Vec::new());
            }
            if no_lights {
                basis.lights = DirectionSet::new(Vec::new());
            }
            for rule in [SamplingRule::Nearest, SamplingRule::Interpolated] {
                let e = SampleMap::with_rule(&entries, &basis, rule).unwrap_err();
                assert!(
                    matches!(e, SolveError::EmptyBasis { .. }),
                    "{no_views} {no_lights} {rule:?}: {e}"
                );
                assert!(e.to_string().contains("at least one of each"), "{e}");
            }
        }
    }
}
