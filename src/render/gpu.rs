//! Headless wgpu renderer: no window, no surface. Renders a `RenderScene` from a `Camera` into
//! offscreen targets and reads them back into a `Frame`.

use std::sync::OnceLock;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use crate::error::{Error, Result};
use crate::render::camera::Camera;
use crate::render::frame::Frame;
use crate::render::mesh::{Mesh, Vertex};
use crate::render::scene::{MAX_LIGHTS, MeshId, Pattern, RenderScene};

const COLOR: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const IDS: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
/// Surface coordinate and depth as f32 bit patterns: integer targets are colour-renderable on
/// every backend (Rgba32Float is not on OpenGL ES / llvmpipe).
const GEO: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Uint;
const DEPTH: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Which of a frame's buffers a render fills (`Frame`'s other fields stay empty). Every mode
/// writes the same bits into the buffers it fills.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Buffers {
    /// The colour image alone (a policy's camera).
    Rgb,
    /// Colour and metric depth (a depth camera).
    RgbDepth,
    /// Metric depth alone, nothing shaded (the exact-track oracle's later frames).
    Depth,
    /// Colour, depth, ids and surface coordinates (ground truth).
    All,
}

/// Which wgpu backend to ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Backend {
    /// `WGPU_BACKEND` if set, else Vulkan, then OpenGL. On Mesa's lavapipe Vulkan meets both
    /// frame-rate targets; GL is faster for RGB alone but slower with all buffers
    /// (see results/bench/render.md).
    #[default]
    Auto,
    Vulkan,
    Gl,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    cam_pos: [f32; 4],
    cam_fwd: [f32; 4],
    ambient: [f32; 4],
    light_dir: [[f32; 4]; MAX_LIGHTS],
    light_col: [[f32; 4]; MAX_LIGHTS],
    counts: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Instance {
    model: [[f32; 4]; 4],
    color: [f32; 4],
    color2: [f32; 4],
    pattern: [f32; 4],
    ids: u32,
    _pad: [u32; 3],
}

struct GpuMesh {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    count: u32,
}

struct Targets {
    width: u32,
    height: u32,
    color: wgpu::Texture,
    ids: wgpu::Texture,
    geo: wgpu::Texture,
    depth: wgpu::Texture,
    read_color: wgpu::Buffer,
    read_ids: wgpu::Buffer,
    read_geo: wgpu::Buffer,
}

/// Where the time of the last `render` went (seconds).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct RenderTimings {
    /// Uniform/instance upload, command encoding and submission.
    pub encode: f64,
    /// Waiting for the GPU (rasterisation and the texture-to-buffer copies).
    pub gpu: f64,
    /// Mapping the staging buffers and unpacking rows into the `Frame`.
    pub readback: f64,
}

pub struct Renderer {
    pub last_timings: RenderTimings,
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    full: wgpu::RenderPipeline,
    rgb_only: wgpu::RenderPipeline,
    rgb_depth: wgpu::RenderPipeline,
    depth_only: wgpu::RenderPipeline,
    globals: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    instances: wgpu::Buffer,
    instance_capacity: usize,
    meshes: Vec<GpuMesh>,
    targets: Option<Targets>,
}

fn padded_row(bytes_per_row: u32) -> u32 {
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    bytes_per_row.div_ceil(align) * align
}

fn no_adapter_help(tried: &str, why: &str) -> Error {
    Error::Runtime(format!(
        "no wgpu adapter found (tried {tried}: {why}). On a machine without a GPU install Mesa's \
         software drivers: `apt-get install mesa-vulkan-drivers libegl1 libegl-mesa0 libgl1-mesa-dri` \
         (scripts/setup.sh does this); with a GPU, install its Vulkan driver."
    ))
}

/// The private runtime directory a headless renderer sets when none is given: one per user
/// (every run of every process once left its own behind in the temp dir), named by the login
/// name or, where none is set (containers, CI), by the user id; per process where neither is
/// known.
fn xdg_runtime_dir() -> std::path::PathBuf {
    let user = std::env::var("USER").or_else(|_| std::env::var("LOGNAME")).ok().filter(|u| !u.is_empty() && u.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)));
    let tag = user.or_else(uid).unwrap_or_else(|| std::process::id().to_string());
    std::env::temp_dir().join(format!("afford2act-xdg-{tag}"))
}

/// The process's user id, as `uid<N>` (Linux: the owner of `/proc/self`).
fn uid() -> Option<String> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata("/proc/self").ok().map(|m| format!("uid{}", m.uid()))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// Whether `dir` is now readable by its owner only (the XDG spec's mode 0700); a directory
/// another user owns cannot be made so, and is not used.
fn private(dir: &std::path::Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).is_ok()
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        true
    }
}

impl Renderer {
    pub fn new(backend: Backend) -> Result<Self> {
        let env = std::env::var("WGPU_BACKEND").ok().filter(|s| !s.is_empty());
        let order: Vec<wgpu::Backends> = match (backend, env) {
            (Backend::Auto, Some(_)) => vec![wgpu::Backends::all().with_env()],
            (Backend::Auto, None) => vec![wgpu::Backends::VULKAN, wgpu::Backends::GL],
            (Backend::Vulkan, _) => vec![wgpu::Backends::VULKAN],
            (Backend::Gl, _) => vec![wgpu::Backends::GL],
        };
        // lavapipe warns on every start without it; a private temp dir is enough headless.
        // Once per process, under a lock: renderers are made on several threads at once
        // (an evaluation's workers, the tests).
        static XDG: std::sync::Once = std::sync::Once::new();
        XDG.call_once(|| {
            if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
                let dir = xdg_runtime_dir();
                if std::fs::create_dir_all(&dir).is_ok() && private(&dir) {
                    // SAFETY: the first renderer's set-up, before any Vulkan or GL instance of
                    // this process reads the environment; later callers wait on the Once.
                    unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
                }
            }
        });
        let mut last_err = String::from("no backend available");
        for backends in &order {
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
            desc.backends = *backends;
            let instance = wgpu::Instance::new(desc);
            let opts = wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                ..Default::default()
            };
            match pollster::block_on(instance.request_adapter(&opts)) {
                Ok(adapter) => return Self::with_adapter(adapter),
                Err(e) => last_err = e.to_string(),
            }
        }
        Err(no_adapter_help(&format!("{order:?}"), &last_err))
    }

    fn with_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        static LOGGED: OnceLock<()> = OnceLock::new();
        LOGGED.get_or_init(|| eprintln!("render: using {} ({:?}, {:?}, driver {})", info.name, info.backend, info.device_type, info.driver_info));
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("afford2act"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| Error::Runtime(format!("wgpu device request failed on {}: {e}", info.name)))?;

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("shader"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("globals"),
            size: std::mem::size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("globals"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
                count: None,
            }],
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("globals"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: globals.as_entire_binding() }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("layout"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let vertex_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3];
        let instance_attrs = wgpu::vertex_attr_array![
            3 => Float32x4, 4 => Float32x4, 5 => Float32x4, 6 => Float32x4,
            7 => Float32x4, 8 => Float32x4, 9 => Float32x4, 10 => Uint32
        ];
        let buffers = [
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &vertex_attrs,
            }),
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Instance>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &instance_attrs,
            }),
        ];
        let make = |entry: &str, targets: &[Option<wgpu::ColorTargetState>]| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &buffers,
                },
                primitive: wgpu::PrimitiveState { cull_mode: Some(wgpu::Face::Back), ..Default::default() },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    targets,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let target = |f| Some(wgpu::ColorTargetState { format: f, blend: None, write_mask: wgpu::ColorWrites::ALL });
        let full = make("fs_full", &[target(COLOR), target(IDS), target(GEO)]);
        let rgb_only = make("fs_rgb", &[target(COLOR)]);
        // Depth as bits in an ids-format target (the ids texture serves both).
        let rgb_depth = make("fs_rgb_depth", &[target(COLOR), target(IDS)]);
        let depth_only = make("fs_depth", &[target(IDS)]);
        let instances = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("instances"),
            size: 64 * std::mem::size_of::<Instance>() as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Renderer { last_timings: RenderTimings::default(), device, queue, info, full, rgb_only, rgb_depth, depth_only, globals, bind_group, instances, instance_capacity: 64, meshes: Vec::new(), targets: None })
    }

    /// Adapter name and backend, for benchmark reports.
    pub fn adapter(&self) -> String {
        format!("{} ({:?}, {:?})", self.info.name, self.info.backend, self.info.device_type)
    }

    /// Adapter, backend and driver (what a results file's provenance records).
    pub fn adapter_and_driver(&self) -> String {
        format!("{}, driver {} {}", self.adapter(), self.info.driver, self.info.driver_info).trim_end().to_string()
    }

    pub fn add_mesh(&mut self, mesh: &Mesh) -> MeshId {
        let vertices = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("vertices"),
            contents: bytemuck::cast_slice(&mesh.vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("indices"),
            contents: bytemuck::cast_slice(&mesh.indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        self.meshes.push(GpuMesh { vertices, indices, count: mesh.indices.len() as u32 });
        MeshId(self.meshes.len() as u32 - 1)
    }

    /// Triangles drawn for a scene.
    pub fn triangles(&self, scene: &RenderScene) -> usize {
        scene.items.iter().filter_map(|i| self.meshes.get(i.mesh.0 as usize)).map(|m| m.count as usize / 3).sum()
    }

    /// Number of meshes uploaded; pass it to `truncate_meshes` to drop later ones.
    pub fn mesh_count(&self) -> usize {
        self.meshes.len()
    }

    pub fn truncate_meshes(&mut self, n: usize) {
        self.meshes.truncate(n);
    }

    fn ensure_targets(&mut self, width: u32, height: u32) {
        if self.targets.as_ref().is_some_and(|t| t.width == width && t.height == height) {
            return;
        }
        let tex = |label, format, usage| {
            self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let rw = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let read = |label, bpp: u32| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (padded_row(width * bpp) * height) as u64,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            })
        };
        self.targets = Some(Targets {
            width,
            height,
            color: tex("color", COLOR, rw),
            ids: tex("ids", IDS, rw),
            geo: tex("geo", GEO, rw),
            depth: tex("depth", DEPTH, wgpu::TextureUsages::RENDER_ATTACHMENT),
            read_color: read("read color", 4),
            read_ids: read("read ids", 4),
            read_geo: read("read geo", 16),
        });
    }

    /// Renders the scene. With `buffers` false only `rgb` is filled (the fast path a policy
    /// needs); with true, also depth, ids and surface coordinates.
    pub fn render(&mut self, scene: &RenderScene, camera: &Camera, buffers: bool) -> Result<Frame> {
        self.render_buffers(scene, camera, if buffers { Buffers::All } else { Buffers::Rgb })
    }

    /// Renders the scene into the buffers `which` names.
    pub fn render_buffers(&mut self, scene: &RenderScene, camera: &Camera, which: Buffers) -> Result<Frame> {
        if scene.lights.len() > MAX_LIGHTS {
            return Err(Error::Runtime(format!("at most {MAX_LIGHTS} lights, got {}", scene.lights.len())));
        }
        if let Some(bad) = scene.items.iter().find(|i| i.mesh.0 as usize >= self.meshes.len()) {
            return Err(Error::Runtime(format!("draw item uses mesh {} but only {} are uploaded", bad.mesh.0, self.meshes.len())));
        }
        let (width, height) = (camera.intrinsics.width, camera.intrinsics.height);
        let t0 = std::time::Instant::now();
        self.ensure_targets(width, height);
        self.upload(scene, camera);

        let t = self.targets.as_ref().expect("targets exist");
        let views = [&t.color, &t.ids, &t.geo].map(|x| x.create_view(&Default::default()));
        let depth_view = t.depth.create_view(&Default::default());
        let bg = scene.background.map(|c| (c as f64).powf(1.0 / 2.2));
        let clear = |c: wgpu::Color| wgpu::Operations { load: wgpu::LoadOp::Clear(c), store: wgpu::StoreOp::Store };
        fn attach(v: &wgpu::TextureView, ops: wgpu::Operations<wgpu::Color>) -> Option<wgpu::RenderPassColorAttachment<'_>> {
            Some(wgpu::RenderPassColorAttachment { view: v, depth_slice: None, resolve_target: None, ops })
        }
        let (rgb, ids, geo) = match which {
            Buffers::Rgb => (true, false, false),
            Buffers::RgbDepth => (true, true, false),
            Buffers::Depth => (false, true, false),
            Buffers::All => (true, true, true),
        };
        let mut attachments = Vec::new();
        if rgb {
            attachments.push(attach(&views[0], clear(wgpu::Color { r: bg[0], g: bg[1], b: bg[2], a: 1.0 })));
        }
        if ids {
            attachments.push(attach(&views[1], clear(wgpu::Color::TRANSPARENT)));
        }
        if geo {
            attachments.push(attach(&views[2], clear(wgpu::Color::TRANSPARENT)));
        }
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("scene"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth_view,
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(match which {
                Buffers::Rgb => &self.rgb_only,
                Buffers::RgbDepth => &self.rgb_depth,
                Buffers::Depth => &self.depth_only,
                Buffers::All => &self.full,
            });
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_vertex_buffer(1, self.instances.slice(..));
            for (k, item) in scene.items.iter().enumerate() {
                let m = &self.meshes[item.mesh.0 as usize];
                pass.set_vertex_buffer(0, m.vertices.slice(..));
                pass.set_index_buffer(m.indices.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..m.count, 0, k as u32..k as u32 + 1);
            }
        }
        let copy = |enc: &mut wgpu::CommandEncoder, tex: &wgpu::Texture, buf: &wgpu::Buffer, bpp: u32| {
            enc.copy_texture_to_buffer(
                tex.as_image_copy(),
                wgpu::TexelCopyBufferInfo {
                    buffer: buf,
                    layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(padded_row(width * bpp)), rows_per_image: Some(height) },
                },
                wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            );
        };
        let mut reads = Vec::new();
        for (on, tex, buf, bpp) in [(rgb, &t.color, &t.read_color, 4), (ids, &t.ids, &t.read_ids, 4), (geo, &t.geo, &t.read_geo, 16)] {
            if on {
                copy(&mut enc, tex, buf, bpp);
                reads.push(buf);
            }
        }
        self.queue.submit([enc.finish()]);
        let t1 = std::time::Instant::now();

        for buf in &reads {
            buf.map_async(wgpu::MapMode::Read, .., |r| {
                if let Err(e) = r {
                    eprintln!("render: readback failed: {e}");
                }
            });
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Runtime(format!("render: GPU wait failed: {e}")))?;
        let t2 = std::time::Instant::now();
        let rows = |buf: &wgpu::Buffer, bpp: u32| -> Result<Vec<u8>> {
            let data = buf.slice(..).get_mapped_range().map_err(|e| Error::Runtime(format!("render: readback failed: {e}")))?;
            let (row, padded) = ((width * bpp) as usize, padded_row(width * bpp) as usize);
            let mut out = Vec::with_capacity(row * height as usize);
            for y in 0..height as usize {
                out.extend_from_slice(&data[y * padded..y * padded + row]);
            }
            Ok(out)
        };
        let mut frame = Frame { width, height, rgb: vec![], depth: vec![], instance_id: vec![], part_id: vec![], surface_coord: vec![] };
        if rgb {
            frame.rgb = rows(&t.read_color, 4)?.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        }
        if geo {
            let ids: Vec<u32> = bytemuck::pod_collect_to_vec(&rows(&t.read_ids, 4)?);
            let geo: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&rows(&t.read_geo, 16)?);
            frame.instance_id = ids.iter().map(|v| (v >> 16) as u16).collect();
            frame.part_id = ids.iter().map(|v| (v & 0xffff) as u16).collect();
            frame.depth = geo.iter().map(|g| g[3]).collect();
            frame.surface_coord = geo.iter().map(|g| [g[0], g[1], g[2]]).collect();
        } else if ids {
            // The ids target holds the depth's bits in these modes.
            frame.depth = bytemuck::pod_collect_to_vec(&rows(&t.read_ids, 4)?);
        }
        for buf in reads {
            buf.unmap();
        }
        self.last_timings = RenderTimings {
            encode: (t1 - t0).as_secs_f64(),
            gpu: (t2 - t1).as_secs_f64(),
            readback: t2.elapsed().as_secs_f64(),
        };
        Ok(frame)
    }

    fn upload(&mut self, scene: &RenderScene, camera: &Camera) {
        let mut g = Globals::zeroed();
        g.view_proj = camera.view_proj().into();
        let p = camera.pose.translation.vector.cast::<f32>();
        let fwd = (camera.pose.rotation * nalgebra::Vector3::z()).cast::<f32>();
        g.cam_pos = [p.x, p.y, p.z, 1.0];
        g.cam_fwd = [fwd.x, fwd.y, fwd.z, 0.0];
        g.ambient = [scene.ambient[0], scene.ambient[1], scene.ambient[2], 0.0];
        for (k, l) in scene.lights.iter().enumerate() {
            g.light_dir[k] = [l.direction[0], l.direction[1], l.direction[2], 0.0];
            g.light_col[k] = [l.color[0] * l.intensity, l.color[1] * l.intensity, l.color[2] * l.intensity, 0.0];
        }
        g.counts[0] = scene.lights.len() as u32;
        self.queue.write_buffer(&self.globals, 0, bytemuck::bytes_of(&g));

        let inst: Vec<Instance> = scene
            .items
            .iter()
            .map(|it| {
                let m = &it.material;
                let kind = match m.pattern {
                    Pattern::Solid => 0.0,
                    Pattern::Checker => 1.0,
                    Pattern::Stripes => 2.0,
                    Pattern::Noise => 3.0,
                };
                Instance {
                    model: it.pose.to_homogeneous().cast::<f32>().into(),
                    color: [m.color[0], m.color[1], m.color[2], m.specular],
                    color2: [m.color2[0], m.color2[1], m.color2[2], m.shininess],
                    pattern: [kind, m.scale, 0.0, 0.0],
                    ids: (it.instance_id as u32) << 16 | it.part_id as u32,
                    _pad: [0; 3],
                }
            })
            .collect();
        if inst.len() > self.instance_capacity {
            self.instance_capacity = inst.len().next_power_of_two();
            self.instances = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("instances"),
                size: (self.instance_capacity * std::mem::size_of::<Instance>()) as u64,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
        }
        if !inst.is_empty() {
            self.queue.write_buffer(&self.instances, 0, bytemuck::cast_slice(&inst));
        }
    }
}
