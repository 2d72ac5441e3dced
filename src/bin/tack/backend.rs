//! `--backend`: which Burn device runs the network.

use anyhow::Result;
use burn::tensor::Device;

/// Compute backends the CLI offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendArg {
    /// Burn's flex CPU backend (SIMD, all cores).
    Flex,
    /// Burn's wgpu backend: Vulkan (or Metal/DX12) on a GPU; needs `--features wgpu`.
    Wgpu,
}

impl BackendArg {
    /// The name `--backend` takes, for output and messages.
    pub fn name(self) -> &'static str {
        match self {
            BackendArg::Flex => "flex",
            BackendArg::Wgpu => "wgpu",
        }
    }
}

/// The device of a backend.
pub fn device(backend: BackendArg) -> Result<Device> {
    match backend {
        BackendArg::Flex => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        BackendArg::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(not(feature = "wgpu"))]
        BackendArg::Wgpu => anyhow::bail!(
            "this tack was built without the wgpu backend; rebuild with `cargo build --release --features wgpu`"
        ),
    }
}
