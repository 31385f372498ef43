//! The one place that creates the wgpu instance, picks the adapter and opens the device.
//! Headless: no window, no surface, no display. On machines without a GPU it runs on Mesa's CPU
//! drivers (Vulkan lavapipe, or OpenGL llvmpipe through EGL).

use std::str::FromStr;

use crate::Error;
use crate::error::Param;

/// Environment variable that picks the backend when no `--backend` flag is given.
pub const BACKEND_ENV: &str = "SMC_SERVO_BACKEND";

/// Which wgpu backend to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendChoice {
    /// The best Vulkan adapter (hardware before software), else the best GL one.
    Auto,
    /// Vulkan only (lavapipe on CPU-only machines).
    Vulkan,
    /// OpenGL through EGL only (llvmpipe on CPU-only machines).
    Gl,
}

impl FromStr for BackendChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" | "" => Ok(BackendChoice::Auto),
            "vulkan" | "vk" => Ok(BackendChoice::Vulkan),
            "gl" | "gles" | "opengl" => Ok(BackendChoice::Gl),
            other => Err(Error::param(Param::Backend, Some(other.into()), "expected vulkan, gl or auto")),
        }
    }
}

impl BackendChoice {
    /// The choice if given, else `SMC_SERVO_BACKEND`, else `auto`.
    pub fn resolve(choice: Option<BackendChoice>) -> Result<Self, Error> {
        match choice {
            Some(c) => Ok(c),
            None => match std::env::var(BACKEND_ENV) {
                Ok(v) => v.parse().map_err(|_| {
                    Error::file(format!("{BACKEND_ENV}={v}"), "expected vulkan, gl or auto (the environment variable)")
                }),
                Err(_) => Ok(BackendChoice::Auto),
            },
        }
    }

    fn backends(self) -> wgpu::Backends {
        match self {
            BackendChoice::Auto => wgpu::Backends::VULKAN | wgpu::Backends::GL,
            BackendChoice::Vulkan => wgpu::Backends::VULKAN,
            BackendChoice::Gl => wgpu::Backends::GL,
        }
    }
}

/// Mesa's llvmpipe (behind lavapipe and GL) hands each draw to a thread pool. For runs that
/// render only the 100×100 tracking window the hand-offs cost more than they give: measured on
/// 2 cores, the paper run goes from 2 230–2 650 to 2 850–3 410 fps with `LP_NUM_THREADS=0`
/// (GPU tracker path: 1 130–1 310 → 1 400–1 515; a rendered sweep on 2 threads 0.95 → 0.74–0.80
/// s), while whole frames get slower (frame render
/// 439 → 709 µs, frame dumps 235–259 → 201–248 fps). So: 0 for window-only work, Mesa's default
/// otherwise — and never over the user's own setting. Returns the value to set, if any; it must
/// be set before the first instance is created, while the process has one thread.
pub fn llvmpipe_threads(window_only: bool) -> Option<&'static str> {
    (window_only && std::env::var_os("LP_NUM_THREADS").is_none()).then_some("0")
}

/// What adapter is in use, for logs, summaries and sidecars.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct AdapterReport {
    /// The adapter's name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// `vulkan` or `gl`.
    pub backend: String,
    /// `discrete`, `integrated`, `virtual`, `cpu` or `other`.
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
}

impl AdapterReport {
    /// Whether the adapter is a CPU (software) implementation such as lavapipe or llvmpipe.
    pub fn is_cpu(&self) -> bool {
        self.device_type == "cpu"
    }
}

impl std::fmt::Display for AdapterReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {})", self.name, self.backend, self.device_type)
    }
}

/// An open device and its queue.
pub struct Gpu {
    /// The wgpu device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter it was opened on.
    pub adapter: wgpu::Adapter,
    /// What the adapter is, for logs.
    pub report: AdapterReport,
    /// Objects made once per device and shared by everything that renders on it
    /// ([`Gpu::shared`]).
    shared: std::sync::Mutex<Vec<std::sync::Arc<dyn std::any::Any + Send + Sync>>>,
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let t = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    (t, if info.backend == wgpu::Backend::Vulkan { 0 } else { 1 })
}

impl Gpu {
    /// Open the best adapter for `choice`. No adapter → a runtime error (exit 1) that names the
    /// Debian package providing a software driver.
    ///
    /// `auto` opens GL only when Vulkan has no adapter. Mesa's EGL loads its DRI driver with
    /// `RTLD_GLOBAL`, which puts Mesa's libLLVM into the process's global symbol scope; a library
    /// loaded later that carries its own LLVM with default visibility (triton, which
    /// `torch.optim` imports) then binds its LLVM calls to Mesa's and crashes. The Vulkan loader
    /// opens lavapipe `RTLD_LOCAL`, so its LLVM stays private. (`gl` chosen explicitly still
    /// loads the DRI driver; ARCHITECTURE.md and the Python README say so.)
    pub fn open(choice: BackendChoice) -> Result<Gpu, Error> {
        let tries: &[wgpu::Backends] = match choice {
            BackendChoice::Auto => &[wgpu::Backends::VULKAN, wgpu::Backends::GL],
            c => &[c.backends()],
        };
        let mut found = None;
        for backends in tries {
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
            desc.backends = *backends;
            let instance = wgpu::Instance::new(desc);
            let mut adapters = pollster::block_on(instance.enumerate_adapters(*backends));
            adapters.sort_by_key(|a| rank(&a.get_info()));
            if let Some(a) = adapters.into_iter().next() {
                found = Some(a);
                break;
            }
        }
        let adapter = found.ok_or_else(|| {
            let what = match choice {
                BackendChoice::Auto => "Vulkan or GL",
                BackendChoice::Vulkan => "Vulkan",
                BackendChoice::Gl => "GL",
            };
            Error::Runtime(format!(
                "no {what} GPU adapter found; for a software driver install `mesa-vulkan-drivers` (Vulkan lavapipe) or `libegl-mesa0` (GL llvmpipe)"
            ))
        })?;
        let info = adapter.get_info();
        let report = AdapterReport {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend).to_lowercase(),
            device_type: match info.device_type {
                wgpu::DeviceType::DiscreteGpu => "discrete",
                wgpu::DeviceType::IntegratedGpu => "integrated",
                wgpu::DeviceType::VirtualGpu => "virtual",
                wgpu::DeviceType::Cpu => "cpu",
                wgpu::DeviceType::Other => "other",
            }
            .into(),
            driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("smc-servo"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Runtime(format!("cannot open GPU device on {report}: {e}")))?;
        Ok(Gpu { device, queue, adapter, report, shared: Default::default() })
    }

    /// The device's one `T`, made by `make` the first time it is asked for. For pipelines: a
    /// CPU driver compiles a pipeline's shaders at its first draws, once per pipeline object,
    /// so every renderer and batch on one device drawing with the same objects compiles them
    /// once (a run's look-ahead has two batches; a sweep two half-batches per job).
    pub fn shared<T: std::any::Any + Send + Sync>(&self, make: impl FnOnce() -> T) -> std::sync::Arc<T> {
        // (A poisoned lock held only a list: its contents are still whole.)
        let mut list = self.shared.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(t) = list.iter().find_map(|a| a.clone().downcast::<T>().ok()) {
            return t;
        }
        let t = std::sync::Arc::new(make());
        list.push(t.clone());
        t
    }

    /// Block until all submitted work is done.
    pub fn wait(&self) -> Result<(), Error> {
        self.device
            .poll(wgpu::PollType::Wait { submission_index: None, timeout: None })
            .map(|_| ())
            .map_err(|e| Error::Runtime(format!("GPU wait failed: {e}")))
    }

    /// Read `size` bytes of a MAP_READ buffer (after the copies into it were submitted).
    pub fn read_buffer(&self, buffer: &wgpu::Buffer, size: u64, out: &mut Vec<u8>) -> Result<(), Error> {
        let slice = buffer.slice(..size);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        match rx.recv() {
            Ok(Ok(())) => {}
            _ => return Err(Error::Runtime("GPU buffer mapping failed".into())),
        }
        take_mapped(buffer, size, out)
    }
}

/// Copy the first `size` bytes of a mapped buffer into `out` and unmap it.
pub fn take_mapped(buffer: &wgpu::Buffer, size: u64, out: &mut Vec<u8>) -> Result<(), Error> {
    {
        let view =
            buffer.slice(..size).get_mapped_range().map_err(|e| Error::Runtime(format!("GPU buffer mapping: {e}")))?;
        out.clear();
        out.extend_from_slice(&view);
    }
    buffer.unmap();
    Ok(())
}
