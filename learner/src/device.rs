//! Where the learner's tensors live (`learner.device`): the CPU, the first CUDA device, or
//! whichever of the two this machine has. Only the choice; what runs where is the networks',
//! optimizers' and minibatches' business.

use cocrit_protocol::LearnerDevice;
use tch::{Cuda, Device};

/// A device the config asks for that this machine does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    #[error(
        "learner.device = cuda, but libtorch sees no CUDA device here (CUDA devices: {devices}); allowed on this machine: cpu or auto (auto uses a GPU where there is one)"
    )]
    NoCuda { devices: i64 },
}

/// The device `choice` names, given whether libtorch sees a CUDA device.
pub fn resolve_with(choice: LearnerDevice, cuda_devices: i64) -> Result<Device, DeviceError> {
    match (choice, cuda_devices > 0) {
        (LearnerDevice::Cpu, _) | (LearnerDevice::Auto, false) => Ok(Device::Cpu),
        (LearnerDevice::Cuda | LearnerDevice::Auto, true) => Ok(Device::Cuda(0)),
        (LearnerDevice::Cuda, false) => Err(DeviceError::NoCuda { devices: cuda_devices }),
    }
}

/// The device `choice` names on this machine; `auto` without a GPU says once that it falls
/// back to the CPU.
pub fn resolve(choice: LearnerDevice) -> Result<Device, DeviceError> {
    let devices = if Cuda::is_available() { Cuda::device_count() } else { 0 };
    let device = resolve_with(choice, devices)?;
    match (choice, device) {
        (LearnerDevice::Auto, Device::Cpu) => tracing::info!("learner.device = auto: no CUDA device here, the learner runs on the CPU"),
        (_, Device::Cuda(i)) => tracing::info!(device = i, "the learner runs on CUDA device {i}"),
        _ => {}
    }
    Ok(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuda_without_a_gpu_is_an_error_naming_the_device_and_auto_falls_back_to_the_cpu() {
        let e = resolve_with(LearnerDevice::Cuda, 0).unwrap_err().to_string();
        assert!(e.contains("learner.device = cuda") && e.contains("no CUDA device") && e.contains("cpu or auto"), "{e}");
        assert_eq!(resolve_with(LearnerDevice::Auto, 0), Ok(Device::Cpu));
        assert_eq!(resolve_with(LearnerDevice::Auto, 2), Ok(Device::Cuda(0)));
        assert_eq!(resolve_with(LearnerDevice::Cuda, 1), Ok(Device::Cuda(0)));
        assert_eq!(resolve_with(LearnerDevice::Cpu, 1), Ok(Device::Cpu));
    }

    /// On this machine (no GPU): the real libtorch answer, and the one log line of `auto`.
    #[test]
    fn on_a_machine_without_a_gpu_cuda_is_refused_and_auto_runs_on_the_cpu() {
        if Cuda::is_available() {
            return;
        }
        assert!(resolve(LearnerDevice::Cuda).unwrap_err().to_string().contains("learner.device = cuda"));
        assert_eq!(resolve(LearnerDevice::Auto).unwrap(), Device::Cpu);
    }
}
