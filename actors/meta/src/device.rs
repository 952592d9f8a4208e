//! Where a learner's tensors live: `cpu` (the default) or a CUDA device, as a topology
//! names it (`device = "cuda"`, `"cuda:1"`).

use crate::MetaError;
use serde::{Deserialize, Serialize};
use tch::Device;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DeviceSetting {
    #[default]
    Cpu,
    /// CUDA device N (`cuda` is `cuda:0`).
    Cuda(usize),
}

impl TryFrom<String> for DeviceSetting {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        match s.as_str() {
            "cpu" => Ok(DeviceSetting::Cpu),
            "cuda" => Ok(DeviceSetting::Cuda(0)),
            other => other
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(DeviceSetting::Cuda)
                .ok_or_else(|| format!("device {s:?} is not one of \"cpu\", \"cuda\", \"cuda:N\"")),
        }
    }
}

impl From<DeviceSetting> for String {
    fn from(d: DeviceSetting) -> String {
        match d {
            DeviceSetting::Cpu => "cpu".into(),
            DeviceSetting::Cuda(n) => format!("cuda:{n}"),
        }
    }
}

impl DeviceSetting {
    /// The libtorch device, or an error saying why a CUDA device cannot be had here.
    pub fn device(self) -> Result<Device, MetaError> {
        match self {
            DeviceSetting::Cpu => Ok(Device::Cpu),
            DeviceSetting::Cuda(n) => {
                let count = if tch::Cuda::is_available() { tch::Cuda::device_count() as usize } else { 0 };
                if n < count {
                    Ok(Device::Cuda(n))
                } else if count == 0 {
                    Err(MetaError::Config(format!(
                        "device \"cuda:{n}\" was asked for, but libtorch finds no CUDA device on this machine; \
                         use device = \"cpu\""
                    )))
                } else {
                    Err(MetaError::Config(format!(
                        "device \"cuda:{n}\" was asked for, but this machine has {count} CUDA device(s): cuda:0..cuda:{}",
                        count - 1
                    )))
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct Cfg {
        device: DeviceSetting,
    }

    #[test]
    fn devices_parse_and_a_missing_cuda_device_is_named() {
        let parse = |s: &str| toml::from_str::<Cfg>(&format!("device = {s:?}")).map(|c| c.device);
        assert_eq!(parse("cpu").unwrap(), DeviceSetting::Cpu);
        assert_eq!(parse("cuda").unwrap(), DeviceSetting::Cuda(0));
        assert_eq!(parse("cuda:3").unwrap(), DeviceSetting::Cuda(3));
        let e = parse("gpu").unwrap_err().to_string();
        assert!(e.contains("device \"gpu\" is not one of \"cpu\", \"cuda\", \"cuda:N\""), "{e}");
        assert_eq!(DeviceSetting::Cpu.device().unwrap(), Device::Cpu);
        // Past the last device there is none, here or on any machine.
        let e = DeviceSetting::Cuda(4096).device().unwrap_err().to_string();
        assert!(e.contains("device \"cuda:4096\" was asked for, but"), "{e}");
    }
}
