//! Where the learner's tensors live (`learner.device`): the CPU, the first CUDA device, or
//! whichever of the two this machine has. Only the choice; what runs where is the networks',
//! optimizers' and minibatches' business.
//!
//! The binaries do not link libtorch's CUDA backend (it costs every process about 0.8 s of
//! start-up and 400 MB resident here): `cuda` and `auto` load it at run time first, which
//! registers it with libtorch as linking would.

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

/// Loads libtorch's CUDA backend (found through the binaries' run-time search path, beside
/// libtorch_cpu); false where it is missing (a CPU-only libtorch).
fn load_cuda_backend() -> bool {
    // SAFETY: dlopen with a constant, nul-terminated name; the handle is kept for the life of
    // the process (never closed), as a linked library would be.
    let handle = unsafe { libc::dlopen(c"libtorch_cuda.so".as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    !handle.is_null()
}

/// The device `choice` names on this machine; `auto` without a GPU says once that it falls
/// back to the CPU.
pub fn resolve(choice: LearnerDevice) -> Result<Device, DeviceError> {
    let backend = choice != LearnerDevice::Cpu && load_cuda_backend();
    let devices = if backend && Cuda::is_available() { Cuda::device_count() } else { 0 };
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

    /// On a machine without a GPU (this one): libtorch's own answer with its CUDA backend
    /// loaded, and the one log line of `auto`.
    #[test]
    fn on_a_machine_without_a_gpu_cuda_is_refused_and_auto_runs_on_the_cpu() {
        if std::path::Path::new("/dev/nvidia0").exists() {
            return;
        }
        assert!(load_cuda_backend(), "the PyPI wheel carries libtorch_cuda beside libtorch_cpu");
        assert!(resolve(LearnerDevice::Cuda).unwrap_err().to_string().contains("learner.device = cuda"));
        assert_eq!(resolve(LearnerDevice::Auto).unwrap(), Device::Cpu);
    }
}
