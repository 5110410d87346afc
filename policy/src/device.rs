//! Where the learner trains: burn's pure-Rust `flex` CPU backend by default, or `wgpu` (a GPU,
//! or Mesa's lavapipe software Vulkan on a CPU) when the crate is built with `--features
//! wgpu`. Actors always run inference on flex; snapshots are plain weight bytes, so the two
//! never need the same backend.

use burn::prelude::Device;
use serde::{Deserialize, Serialize};

/// The `run.device` setting.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceChoice {
    /// burn-flex on the CPU (default).
    #[default]
    Flex,
    /// burn-wgpu: the default adapter (a discrete GPU when there is one; lavapipe on a CPU).
    Wgpu,
}

impl DeviceChoice {
    /// Whether this build can run it.
    pub fn available(self) -> bool {
        match self {
            DeviceChoice::Flex => true,
            DeviceChoice::Wgpu => cfg!(feature = "wgpu"),
        }
    }

    /// The inference device (no autodiff); [`Device::autodiff`] of it trains.
    ///
    /// # Panics
    /// For [`DeviceChoice::Wgpu`] in a build without the `wgpu` feature (config validation
    /// refuses that first, see [`Self::available`]).
    pub fn device(self) -> Device {
        match self {
            DeviceChoice::Flex => Device::flex(),
            #[cfg(feature = "wgpu")]
            DeviceChoice::Wgpu => Device::wgpu(burn::tensor::DeviceKind::DefaultDevice),
            #[cfg(not(feature = "wgpu"))]
            DeviceChoice::Wgpu => {
                panic!("run.device = \"wgpu\" needs the learner built with --features wgpu")
            }
        }
    }
}
