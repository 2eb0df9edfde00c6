//! DLDL learning: the Table II networks, the losses of Algorithm 1, the trainer,
//! checkpoints and the latent library. Built on burn; the CPU backend (flex) is the
//! default, CUDA and LibTorch come with the `cuda` and `tch` cargo features.

pub mod act;
pub mod adam;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod encode;
pub mod latent_map;
pub mod losses;
pub mod metrics;
pub mod nets;
pub mod params;
pub mod trainer;

pub use checkpoint::Checkpoint;
pub use config::TrainConfig;
pub use trainer::{Dims, Dldl, StepMetrics};

use anyhow::{bail, Result};
use burn::tensor::Device;
use rand::Rng;

/// A random latent, z ~ U(-1, 1)^dim (DESIGN section 3: how evaluation samples z): what
/// `dldl eval --latents random` and `encode`'s random-latent fit use.
pub fn random_latent(rng: &mut impl Rng, dim: usize) -> Vec<f32> {
    (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// The burn device a `--device` name stands for (plain, without autodiff).
pub fn device(name: &str) -> Result<Device> {
    match name {
        "cpu" | "flex" => Ok(Device::flex()),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        // burn marks its LibTorch backend deprecated; it still builds and trains (docs/benchmarks.md, "Training step").
        #[cfg(feature = "tch")]
        #[allow(deprecated)]
        "libtorch" => Ok(Device::libtorch()),
        other => {
            let mut known = vec!["cpu"];
            if cfg!(feature = "cuda") {
                known.push("cuda");
            }
            if cfg!(feature = "tch") {
                known.push("libtorch");
            }
            bail!("unknown device `{other}` for this build (known: {}; CUDA and LibTorch need the `cuda` / `tch` cargo features)", known.join(", "))
        }
    }
}

/// Keeps freed tensor buffers in the process heap instead of returning them to the OS.
///
/// Every CPU tensor op allocates its output (1-4 MB at Table II sizes); glibc serves
/// such sizes with fresh `mmap`s, so each op paid page faults on first touch (15 % of
/// a training step in `perf`). Raising the mmap and trim thresholds recycles them:
/// `dldl bench train` went from 120 to 105 ms per iteration.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    unsafe {
        // Safety: mallopt only changes allocator parameters; called before training starts.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
