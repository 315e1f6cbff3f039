//! The GPU path through wgpu: device selection, buffers and readback, and the two
//! reconstruction kernels ([`gather`], [`matmul`]), each beside its shader in `shaders/`.
//! [`Reconstructor`] runs them on a device the caller owns (a viewer's, say) or on one
//! made by [`GpuContext::new`]. [`decode`] decodes whole images at one view and light;
//! [`surface`] makes a BTF a material that a caller's own shaders evaluate per pixel.

pub mod decode;
pub mod gather;
pub mod matmul;
mod reconstructor;
pub mod surface;
pub mod tune;

pub use reconstructor::{
    scoped, GpuCoefficients, GpuOutputs, GpuProblem, GpuTimes, Reconstructor, ReconstructorOptions,
};

use thiserror::Error;
use wgpu::util::DeviceExt;

/// Errors of the GPU path.
#[derive(Debug, Error)]
pub enum GpuError {
    /// No adapter of the requested kind.
    #[error("no {0} GPU adapter found")]
    NoAdapter(&'static str),
    /// The device could not be created.
    #[error("cannot create a device on '{adapter}': {message}")]
    Device { adapter: String, message: String },
    /// The device reported an error (out of memory, validation) while btfgpu worked on it.
    #[error("GPU error while {what}: {message}")]
    Wgpu { what: String, message: String },
    /// Mapping a buffer for readback failed.
    #[error("GPU readback failed")]
    Readback(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// A problem too large for the device's limits.
    #[error("{0}")]
    Limits(String),
    /// Decode inputs that do not fit together (channels, color model, row lengths).
    #[error("{0}")]
    Decode(String),
    /// The problem itself (lambda, singular normal equations).
    #[error(transparent)]
    Solve(#[from] crate::solve::SolveError),
}

/// Which adapters may be used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// Only a hardware GPU (integrated, discrete or virtual), never a CPU driver.
    Hardware,
    /// Any adapter, CPU drivers such as Mesa lavapipe included (hardware preferred).
    Any,
}

/// A device and queue made by btfgpu, with the adapter's description.
pub struct GpuContext {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter it runs on.
    pub info: wgpu::AdapterInfo,
}

impl GpuContext {
    /// Picks an adapter (hardware first) and creates a device with the adapter's own
    /// limits, so large bindings are allowed where the adapter allows them, and with
    /// subgroups where the adapter has them.
    pub fn new(choice: AdapterChoice) -> Result<Self, GpuError> {
        Self::with_features(choice, wgpu::Features::empty())
    }

    /// [`GpuContext::new`], also enabling those of `wanted` the adapter has (the
    /// benchmarks ask for timestamp queries this way; `device.features()` says which
    /// were granted).
    pub(crate) fn with_features(
        choice: AdapterChoice,
        wanted: wgpu::Features,
    ) -> Result<Self, GpuError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let rank = |a: &wgpu::Adapter| match a.get_info().device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            wgpu::DeviceType::Other => 3,
            wgpu::DeviceType::Cpu => 4,
        };
        let adapter = adapters
            .into_iter()
            .filter(|a| choice == AdapterChoice::Any || rank(a) < 3)
            .min_by_key(rank)
            .ok_or(GpuError::NoAdapter(match choice {
                AdapterChoice::Hardware => "hardware",
                AdapterChoice::Any => "",
            }))?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("btfgpu"),
            required_limits: adapter.limits(),
            // Subgroups where the adapter has them: the multiply's fastest kernel on CPU
            // drivers uses them (gpu::matmul::Kernel::Texture).
            required_features: adapter.features() & (wanted | wgpu::Features::SUBGROUP),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device {
            adapter: info.name.clone(),
            message: e.to_string(),
        })?;
        Ok(Self {
            device,
            queue,
            info,
        })
    }

    /// A one-line description of the adapter.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.device_type, self.info.backend
        )
    }
}

/// The largest storage binding the device allows, in bytes.
pub(crate) fn binding_limit(device: &wgpu::Device) -> u64 {
    let l = device.limits();
    l.max_storage_buffer_binding_size.min(l.max_buffer_size)
}

/// A storage buffer holding `data`.
pub fn storage_buffer<T: bytemuck::Pod>(
    device: &wgpu::Device,
    label: &str,
    data: &[T],
) -> wgpu::Buffer {
    // wgpu rejects zero-sized bindings: keep at least 16 bytes.
    let bytes: &[u8] = bytemuck::cast_slice(data);
    let padded;
    let contents = if bytes.len() < 16 {
        padded = {
            let mut v = bytes.to_vec();
            v.resize(16, 0);
            v
        };
        &padded[..]
    } else {
        bytes
    };
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
    })
}

/// An uninitialised storage buffer of `bytes` (at least 16).
pub fn output_buffer(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// A uniform buffer holding `data`.
pub fn uniform_buffer<T: bytemuck::Pod>(
    device: &wgpu::Device,
    label: &str,
    data: &T,
) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::bytes_of(data),
        usage: wgpu::BufferUsages::UNIFORM,
    })
}

/// Copies the first `count` elements of a buffer back to the CPU. The copy goes through a
/// MAP_READ staging buffer (storage buffers cannot be mapped), and the device is polled
/// until the map completes.
pub fn read_buffer<T: bytemuck::Pod>(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    buffer: &wgpu::Buffer,
    count: usize,
) -> Result<Vec<T>, GpuError> {
    let bytes = (count * std::mem::size_of::<T>()) as u64;
    if bytes == 0 {
        return Ok(Vec::new());
    }
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("btfgpu readback"),
        size: bytes.next_multiple_of(4),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
        label: Some("btfgpu readback"),
    });
    enc.copy_buffer_to_buffer(buffer, 0, &staging, 0, bytes.next_multiple_of(4));
    queue.submit([enc.finish()]);
    let slice = staging.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| GpuError::Readback(Box::new(e)))?;
    rx.recv()
        .map_err(|e| GpuError::Readback(Box::new(e)))?
        .map_err(|e| GpuError::Readback(Box::new(e)))?;
    let out = {
        let view = slice
            .get_mapped_range()
            .map_err(|e| GpuError::Readback(Box::new(e)))?;
        bytemuck::cast_slice::<u8, T>(&view[..count * std::mem::size_of::<T>()]).to_vec()
    };
    staging.unmap();
    Ok(out)
}

/// Creates a compute pipeline from WGSL source with its default layout. `checked: false`
/// drops the bounds checks wgpu injects: only for kernels whose every index is in range
/// by construction (clamped or guarded in the shader, tables built by the host) and whose
/// launcher checks every buffer's size before dispatch. Crate-private for that reason: the
/// public launchers are safe to call with any buffers.
pub(crate) fn pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &str,
    checked: bool,
) -> wgpu::ComputePipeline {
    let desc = wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    };
    let module = if checked {
        device.create_shader_module(desc)
    } else {
        // SAFETY: the caller guarantees every buffer access of the shader is in bounds.
        unsafe { device.create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked()) }
    };
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(label),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    })
}

/// A bind group of buffers at bindings 0, 1, ... of group 0 of a pipeline.
pub fn bind_group(
    device: &wgpu::Device,
    pipeline: &wgpu::ComputePipeline,
    label: &str,
    buffers: &[&wgpu::Buffer],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = buffers
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry {
            binding: i as u32,
            resource: b.as_entire_binding(),
        })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    })
}
