//! Launcher of `shaders/gather.wgsl`: per texel, its measurements from the image stack,
//! color-transformed, into the measurement matrices, and a validity flag per texel.
//!
//! Uniform layout (`Params`, 16 bytes): `texels, stride, n_y, n_c` (u32 each).

use bytemuck::{Pod, Zeroable};

/// Invocations per workgroup (one texel each).
pub(crate) const WORKGROUP: u32 = 64;

/// The shader's uniform block.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GatherParams {
    /// Texels in the chunk.
    pub texels: u32,
    /// Row stride of the measurement matrices (texels padded to a multiple of 4).
    pub stride: u32,
    /// Y samples.
    pub n_y: u32,
    /// U and V samples.
    pub n_c: u32,
}

/// Flag bit: some Y sample of the texel is invalid.
pub const FLAG_Y: u32 = 1;
/// Flag bit: some U/V sample of the texel is invalid.
pub const FLAG_C: u32 = 2;

/// The WGSL source with the workgroup size, the color model's constants and the flag
/// bits substituted from their Rust definitions.
pub fn source() -> String {
    use crate::color::{EPS, KB_U, KG_U, KG_V, KR_V, Y_MIN};
    let f = |x: f64| format!("{x:?}");
    include_str!("../../shaders/gather.wgsl")
        .replace("{{WG}}", &WORKGROUP.to_string())
        .replace("{{EPS}}", &f(EPS))
        .replace("{{Y_MIN}}", &f(Y_MIN))
        .replace("{{KR_V}}", &f(KR_V))
        .replace("{{KG_U}}", &f(KG_U))
        .replace("{{KG_V}}", &f(KG_V))
        .replace("{{KB_U}}", &f(KB_U))
        .replace("{{FLAG_Y}}", &FLAG_Y.to_string())
        .replace("{{FLAG_C}}", &FLAG_C.to_string())
}

/// The gather pipeline.
pub struct GatherKernel {
    pipeline: wgpu::ComputePipeline,
}

/// Buffers of one gather launch, in binding order after the uniform.
pub struct GatherBuffers<'a> {
    /// planes x texels.
    pub stack: &'a wgpu::Buffer,
    /// Per Y sample: plane | rgb << 31.
    pub samples_y: &'a wgpu::Buffer,
    /// Per U/V sample: the R plane.
    pub samples_c: &'a wgpu::Buffer,
    /// n_y x stride output.
    pub sb_y: &'a wgpu::Buffer,
    /// 2 n_c x stride output.
    pub sb_c: &'a wgpu::Buffer,
    /// texels output.
    pub flags: &'a wgpu::Buffer,
}

impl GatherKernel {
    /// Compiles the kernel.
    pub fn new(device: &wgpu::Device) -> Self {
        Self {
            pipeline: super::pipeline(device, "btfgpu gather", &source(), true),
        }
    }

    /// Records one launch into `encoder`.
    pub fn encode(
        &self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        params: GatherParams,
        bufs: &GatherBuffers<'_>,
    ) {
        let uniform = super::uniform_buffer(device, "btfgpu gather params", &params);
        let bg = super::bind_group(
            device,
            &self.pipeline,
            "btfgpu gather",
            &[
                &uniform,
                bufs.stack,
                bufs.samples_y,
                bufs.samples_c,
                bufs.sb_y,
                bufs.sb_c,
                bufs.flags,
            ],
        );
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("btfgpu gather"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(params.texels.div_ceil(WORKGROUP), 1, 1);
    }
}

/// The gather's sample tables for a stack: per Y sample its plane (| 1 << 31 for rgb), per
/// U/V sample its R plane, and the total plane count. Planes are numbered image by image:
/// one for a mono image, three (R, G, B) for an rgb one. An error, not a panic, when the
/// sampling was made for another stack (`sample_tables_for`).
pub fn sample_tables(
    stack: &crate::solve::Stack,
    sampling: &crate::solve::SampleMap,
) -> Result<(Vec<u32>, Vec<u32>, usize), super::GpuError> {
    let kinds: Vec<_> = stack.images.iter().map(|(k, _)| *k).collect();
    sample_tables_for(&kinds, sampling)
}

/// [`sample_tables`] for a capture whose images have `kinds` (in order); an error when
/// the sampling uses an image the list does not have, or an rgb sample of a mono image.
pub(crate) fn sample_tables_for(
    kinds: &[crate::capture::Kind],
    sampling: &crate::solve::SampleMap,
) -> Result<(Vec<u32>, Vec<u32>, usize), super::GpuError> {
    use crate::capture::Kind;
    let mut plane_of_image = Vec::with_capacity(kinds.len());
    let mut planes = 0;
    for kind in kinds {
        plane_of_image.push(planes);
        planes += if *kind == Kind::Rgb { 3 } else { 1 };
    }
    let bad = |m: String| super::GpuError::Limits(format!("sample tables: {m}"));
    let mut y = Vec::with_capacity(sampling.images[0].len());
    for &i in &sampling.images[0] {
        let kind = kinds
            .get(i)
            .ok_or_else(|| bad(format!("the sampling uses image {i} of {}", kinds.len())))?;
        let bit = if *kind == Kind::Rgb { 1u32 << 31 } else { 0 };
        y.push(plane_of_image[i] as u32 | bit);
    }
    let mut c = Vec::with_capacity(sampling.images[1].len());
    for &i in &sampling.images[1] {
        match kinds.get(i) {
            Some(Kind::Rgb) => c.push(plane_of_image[i] as u32),
            Some(_) => return Err(bad(format!("a color sample of mono image {i}"))),
            None => {
                return Err(bad(format!(
                    "the sampling uses image {i} of {}",
                    kinds.len()
                )))
            }
        }
    }
    Ok((y, c, planes))
}

#[cfg(test)]
mod tests {
    use crate::capture::Kind;
    use crate::directions::SamplingRule;
    use crate::solve::{Prior, SampleMap, Weighting};

    fn sampling(y: Vec<usize>, c: Vec<usize>) -> SampleMap {
        SampleMap {
            rows: [vec![0; y.len()], vec![0; c.len()], vec![0; c.len()]],
            images: [y, c.clone(), c],
            pairs: vec![],
            taps: vec![],
            rule: SamplingRule::Nearest,
            max_distance_deg: 0.0,
            image_weights: vec![],
            weighting: Weighting::default(),
            prior: Prior::default(),
            prior_mean: None,
            anchor: 0.0,
        }
    }

    #[test]
    fn sample_tables_number_planes_and_refuse_a_sampling_of_another_capture() {
        let kinds = [Kind::Mono, Kind::Rgb, Kind::Mono];
        // Planes: image 0 -> 0, image 1 -> 1..=3 (rgb), image 2 -> 4.
        let (y, c, planes) = super::sample_tables_for(&kinds, &sampling(vec![0, 1, 2], vec![1]))
            .expect("a sampling of this capture");
        assert_eq!(y, vec![0, 1 | 1 << 31, 4]);
        assert_eq!(c, vec![1]);
        assert_eq!(planes, 5);
        // An image the capture does not have, and a color sample of a mono image: errors
        // that say so, not panics.
        let e = super::sample_tables_for(&kinds, &sampling(vec![3], vec![])).unwrap_err();
        assert!(e.to_string().contains("image 3 of 3"), "{e}");
        let e = super::sample_tables_for(&kinds, &sampling(vec![0], vec![2])).unwrap_err();
        assert!(
            e.to_string().contains("color sample of mono image 2"),
            "{e}"
        );
    }
}
