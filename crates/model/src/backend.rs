//! The burn backend a run uses, chosen by name (`--backend flex|ndarray|wgpu`) among those
//! compiled in. Devices are always built from this choice, never from `Device::default()`, which
//! picks wgpu whenever it is compiled in, even on a machine without a GPU.

use std::fmt;
use std::str::FromStr;

use burn::prelude::Device;
use serde::{Deserialize, Serialize};

/// A burn backend by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// burn's pure-Rust CPU backend (rayon + SIMD + gemm): the CPU default.
    #[default]
    Flex,
    /// burn's deprecated ndarray CPU backend (cargo feature `ndarray`, on by default).
    Ndarray,
    /// The GPU through wgpu's default adapter (cargo feature `wgpu`).
    Wgpu,
}

/// The backend asked for is not in this build.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BackendError {
    #[error("backend `{0}` is not compiled into this build; rebuild with `--features {0}`")]
    NotCompiled(BackendKind),
    #[error("unknown backend `{0}`; expected one of flex, ndarray, wgpu")]
    Unknown(String),
}

impl BackendKind {
    pub const ALL: [BackendKind; 3] = [BackendKind::Flex, BackendKind::Ndarray, BackendKind::Wgpu];

    /// The name on the command line, in configs, and in burn's `BURN_DEVICE` variable.
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Flex => "flex",
            BackendKind::Ndarray => "ndarray",
            BackendKind::Wgpu => "wgpu",
        }
    }

    /// Whether this build can run the backend.
    pub fn is_compiled(self) -> bool {
        match self {
            BackendKind::Flex => true,
            BackendKind::Ndarray => cfg!(feature = "ndarray"),
            BackendKind::Wgpu => cfg!(feature = "wgpu"),
        }
    }

    /// An inference device of this backend (wrap it with `.autodiff()` to train).
    pub fn device(self) -> Result<Device, BackendError> {
        match self {
            BackendKind::Flex => Ok(Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            BackendKind::Ndarray => Ok(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            BackendKind::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[allow(unreachable_patterns)]
            other => Err(BackendError::NotCompiled(other)),
        }
    }

    /// Points burn's fallback device at this backend: burn uses `Device::default()` where it has
    /// no device at hand (loading optimizer state does), and that is wgpu whenever wgpu is
    /// compiled in. Call it first thing in `main`, before any other thread exists; a
    /// `BURN_DEVICE` already set wins.
    pub fn pin_default_device(self) {
        if std::env::var_os("BURN_DEVICE").is_none() {
            // SAFETY: the caller runs this before starting any other thread (see above).
            unsafe { std::env::set_var("BURN_DEVICE", self.name()) };
        }
    }
}

impl fmt::Display for BackendKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BackendKind {
    type Err = BackendError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL.into_iter().find(|b| b.name() == s).ok_or_else(|| BackendError::Unknown(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for kind in BackendKind::ALL {
            assert_eq!(kind.name().parse::<BackendKind>(), Ok(kind));
        }
        assert_eq!("cuda".parse::<BackendKind>(), Err(BackendError::Unknown("cuda".into())));
    }

    #[test]
    fn compiled_backends_give_devices_and_others_say_how_to_get_them() {
        for kind in BackendKind::ALL {
            match kind.device() {
                Ok(_) => assert!(kind.is_compiled()),
                Err(e) => {
                    assert!(!kind.is_compiled());
                    assert!(e.to_string().contains(&format!("--features {kind}")), "{e}");
                }
            }
        }
    }
}
