//! The wgpu backend of the force-authority map ([`crate::authority`]): compute shaders in WGSL
//! (`max_force.wgsl`, the allocator's exact largest-force search in f32 on the normalised
//! problem; `field.wgsl`, |B| and grad(B^2)), headless on Vulkan.
//!
//! Edge: owns the device. [`authority_backend`] picks a real GPU, else a CPU adapter (Mesa's
//! lavapipe, Debian `mesa-vulkan-drivers`), else the CPU path, and logs which.

use std::borrow::Cow;
use std::sync::mpsc;

use nalgebra::Vector2;
use wgpu::util::DeviceExt;

use crate::authority::{AuthorityBackend, AuthorityError, CellProblem, CpuAuthority, FieldCell};
use crate::control::optimal_allocator::box_faces;
use crate::physics::{CoilFields, Currents};

/// Invocations per submission: keeps each dispatch short (GPU watchdogs).
const CHUNK: u32 = 1 << 20;
const WORKGROUP: u32 = 64;

/// Which backend the caller wants.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// wgpu if an adapter exists (a real GPU first), else the CPU.
    #[default]
    Auto,
    /// wgpu only: an error when no adapter exists.
    Wgpu,
    /// The CPU path.
    Cpu,
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "wgpu" => Ok(BackendChoice::Wgpu),
            "cpu" => Ok(BackendChoice::Cpu),
            other => Err(format!("backend must be auto, wgpu or cpu, not {other:?}")),
        }
    }
}

fn gpu_error(message: impl Into<String>) -> AuthorityError {
    AuthorityError::Backend {
        backend: "wgpu",
        message: message.into(),
    }
}

/// The backend for `choice`, with a log line saying which.
pub fn authority_backend(
    choice: BackendChoice,
) -> Result<Box<dyn AuthorityBackend>, AuthorityError> {
    let backend: Box<dyn AuthorityBackend> = match choice {
        BackendChoice::Cpu => Box::new(CpuAuthority),
        BackendChoice::Wgpu => Box::new(GpuAuthority::new()?),
        BackendChoice::Auto => match GpuAuthority::new() {
            Ok(gpu) => Box::new(gpu),
            Err(e) => {
                tracing::warn!("authority map: {e}; using the CPU path");
                Box::new(CpuAuthority)
            }
        },
    };
    tracing::info!("authority map backend: {}", backend.describe());
    Ok(backend)
}

/// A wgpu device with the two compute pipelines.
pub struct GpuAuthority {
    device: wgpu::Device,
    queue: wgpu::Queue,
    max_force: wgpu::ComputePipeline,
    field: wgpu::ComputePipeline,
    info: wgpu::AdapterInfo,
}

/// Real GPUs first, CPU adapters (lavapipe) last.
fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// The WGSL of the largest-force search, with the allocator's face table in front.
fn max_force_source() -> String {
    let faces = box_faces();
    let signs: Vec<String> = faces
        .iter()
        .map(|s| {
            format!(
                "vec4<f32>({:.1}, {:.1}, {:.1}, {:.1})",
                s[0], s[1], s[2], s[3]
            )
        })
        .collect();
    let free: Vec<String> = faces
        .iter()
        .map(|s| {
            let f: Vec<usize> = (0..4).filter(|&i| s[i] == 0.0).collect();
            let at = |k: usize| f.get(k).copied().unwrap_or(0);
            format!(
                "vec4<u32>({}u, {}u, {}u, {}u)",
                at(0),
                at(1),
                at(2),
                f.len()
            )
        })
        .collect();
    format!(
        "var<private> FACE_SIGN: array<vec4<f32>, 32> = array<vec4<f32>, 32>({});\n\
         var<private> FACE_FREE: array<vec4<u32>, 32> = array<vec4<u32>, 32>({});\n{}",
        signs.join(", "),
        free.join(", "),
        include_str!("max_force.wgsl")
    )
}

impl GpuAuthority {
    /// The best Vulkan adapter, its device and the compiled pipelines.
    pub fn new() -> Result<GpuAuthority, AuthorityError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
        let adapter = adapters
            .into_iter()
            .min_by_key(|a| rank(a.get_info().device_type))
            .ok_or_else(|| gpu_error("no Vulkan adapter (no GPU and no lavapipe)"))?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("microsteer authority"),
            ..Default::default()
        }))
        .map_err(|e| gpu_error(format!("adapter {}: {e}", info.name)))?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = |name: &str, source: String| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(Cow::Owned(source)),
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let max_force = pipeline("max_force.wgsl", max_force_source());
        let field = pipeline("field.wgsl", include_str!("field.wgsl").to_string());
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_error(format!("shader: {e}")));
        }
        Ok(GpuAuthority {
            device,
            queue,
            max_force,
            field,
            info,
        })
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE,
            })
    }

    /// Run `pipeline` over `total` invocations in chunks (the uniform's `offset` and `row`
    /// set by `params(offset, row)`), then read `out` back as f32.
    fn run(
        &self,
        pipeline: &wgpu::ComputePipeline,
        inputs: &[&wgpu::Buffer],
        out_bytes: u64,
        total: u32,
        params: impl Fn(u32, u32) -> Vec<u8>,
    ) -> Result<Vec<f32>, AuthorityError> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("authority out"),
            size: out_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("authority staging"),
            size: out_bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let layout = pipeline.get_bind_group_layout(0);
        let mut offset = 0;
        while offset < total {
            let count = CHUNK.min(total - offset);
            let groups = count.div_ceil(WORKGROUP);
            let x = groups.min(65_535);
            let y = groups.div_ceil(x);
            let uniform = self
                .device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("authority params"),
                    contents: &params(offset, x * WORKGROUP),
                    usage: wgpu::BufferUsages::UNIFORM,
                });
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform.as_entire_binding(),
            }];
            for (k, b) in inputs.iter().enumerate() {
                entries.push(wgpu::BindGroupEntry {
                    binding: k as u32 + 1,
                    resource: b.as_entire_binding(),
                });
            }
            entries.push(wgpu::BindGroupEntry {
                binding: inputs.len() as u32 + 1,
                resource: out.as_entire_binding(),
            });
            let group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("authority"),
                layout: &layout,
                entries: &entries,
            });
            let mut encoder = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: None,
                });
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, &group, &[]);
                pass.dispatch_workgroups(x, y, 1);
            }
            if offset + count >= total {
                encoder.copy_buffer_to_buffer(&out, 0, &staging, 0, out_bytes);
            }
            self.queue.submit([encoder.finish()]);
            offset += count;
        }
        let (tx, rx) = mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .map_err(|e| gpu_error(format!("poll: {e}")))?;
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(gpu_error(e.to_string()));
        }
        rx.recv()
            .map_err(|_| gpu_error("the read-back never completed"))?
            .map_err(|e| gpu_error(format!("read-back: {e}")))?;
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| gpu_error(format!("read-back: {e}")))?;
        let values = view
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        drop(view);
        staging.unmap();
        Ok(values)
    }
}

fn f32_bytes(values: impl IntoIterator<Item = f64>) -> Vec<u8> {
    values
        .into_iter()
        .flat_map(|v| (v as f32).to_le_bytes())
        .collect()
}

fn u32_bytes(values: &[u32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl AuthorityBackend for GpuAuthority {
    fn name(&self) -> &'static str {
        if self.info.device_type == wgpu::DeviceType::Cpu {
            "wgpu-cpu-adapter"
        } else {
            "wgpu-gpu"
        }
    }

    fn describe(&self) -> String {
        let what = if self.info.device_type == wgpu::DeviceType::Cpu {
            "a CPU adapter, not a GPU"
        } else {
            "a GPU"
        };
        format!(
            "{} ({} {:?}, {what}; driver {} {})",
            self.name(),
            self.info.name,
            self.info.backend,
            self.info.driver,
            self.info.driver_info
        )
    }

    fn max_speeds_um_s(
        &self,
        cells: &[CellProblem],
        directions: &[Vector2<f64>],
    ) -> Result<Vec<f64>, AuthorityError> {
        let total = cells.len() as u64 * directions.len() as u64;
        if total == 0 {
            return Ok(Vec::new());
        }
        let total = u32::try_from(total)
            .map_err(|_| gpu_error(format!("{total} cell directions exceed 2^32")))?;
        let qs = f32_bytes(
            cells
                .iter()
                .flat_map(|c| c.scaled_q[0].iter().chain(c.scaled_q[1].iter()).copied()),
        );
        let dirs = f32_bytes(directions.iter().flat_map(|u| [u.x, u.y]));
        let (qs, dirs) = (self.storage("qs", &qs), self.storage("dirs", &dirs));
        let d = directions.len() as u32;
        let r = self.run(
            &self.max_force,
            &[&qs, &dirs],
            total as u64 * 4,
            total,
            |offset, row| u32_bytes(&[total, d, offset, row]),
        )?;
        Ok(r.iter()
            .enumerate()
            .map(|(k, &r)| r as f64 * cells[k / directions.len()].speed_scale_um_s)
            .collect())
    }

    fn field_cells(
        &self,
        cells: &[CoilFields],
        currents: &Currents,
    ) -> Result<Vec<FieldCell>, AuthorityError> {
        if cells.is_empty() {
            return Ok(Vec::new());
        }
        let n = u32::try_from(cells.len()).map_err(|_| gpu_error("too many cells"))?;
        // b: T/A -> mT/A; grad: T/(A m) -> mT/(A mm) is a factor 1.
        let unit = f32_bytes(cells.iter().flat_map(|fields| {
            fields.iter().flat_map(|f| {
                [
                    f.b.x * 1e3,
                    f.b.y * 1e3,
                    f.grad[(0, 0)],
                    f.grad[(0, 1)],
                    f.grad[(1, 0)],
                    f.grad[(1, 1)],
                ]
            })
        }));
        let unit = self.storage("unit fields", &unit);
        let i = currents.0;
        let v = self.run(&self.field, &[&unit], n as u64 * 16, n, |offset, row| {
            let mut p = f32_bytes(i);
            p.extend(u32_bytes(&[n, row, offset, 0]));
            p
        })?;
        Ok(v.chunks_exact(4)
            .map(|c| FieldCell {
                b_mt: c[0] as f64,
                grad_b2_mt2_per_mm: [c[1] as f64, c[2] as f64],
            })
            .collect())
    }
}
