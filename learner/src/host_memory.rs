//! Host memory of CPU tensors as Rust slices, so that a flat parameter buffer goes into a
//! loaned shared-memory sample, and a sampled minibatch into its tensors, with one copy and no
//! allocation, and so that the kernels written here (`tanh`, Adam's step) run over a buffer.
//! The only place in the learner that reads or writes tensor memory by pointer.

use tch::{Device, Kind, Tensor};

/// Whether `tensor` is a contiguous f32 CPU tensor, the kind that has host values here.
pub fn has_host_values(tensor: &Tensor) -> bool {
    tensor.device() == Device::Cpu && tensor.kind() == Kind::Float && tensor.is_contiguous()
}

fn check(tensor: &Tensor) {
    assert!(
        has_host_values(tensor),
        "host memory of a {:?} {:?} tensor (contiguous: {}); only contiguous f32 CPU tensors have one",
        tensor.device(),
        tensor.kind(),
        tensor.is_contiguous()
    );
}

/// The values of a contiguous f32 CPU tensor.
///
/// # Safety
/// No operation may write the tensor's memory (through it or any tensor sharing its storage)
/// while the slice lives.
pub unsafe fn values(tensor: &Tensor) -> &[f32] {
    check(tensor);
    // SAFETY: the memory holds numel initialized f32 values (checked above); the caller keeps
    // it from being written while the slice lives.
    unsafe { std::slice::from_raw_parts(tensor.data_ptr() as *const f32, tensor.numel()) }
}

/// The values of a contiguous f32 CPU tensor, to overwrite.
///
/// # Safety
/// No operation may read or write the tensor's memory (through it or any tensor sharing its
/// storage) while the slice lives.
pub unsafe fn values_mut(tensor: &mut Tensor) -> &mut [f32] {
    check(tensor);
    // SAFETY: as in `values`, and the caller keeps every other access away while it lives.
    unsafe { std::slice::from_raw_parts_mut(tensor.data_ptr() as *mut f32, tensor.numel()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_read_and_write_the_tensors_memory_and_other_tensors_are_refused() {
        let mut t = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        // SAFETY: nothing else touches `t` while the slices live.
        unsafe { values_mut(&mut t)[1] = 5.0 };
        assert_eq!(unsafe { values(&t) }, &[1.0, 5.0, 3.0]);
        let strided = Tensor::zeros([2, 2], (Kind::Float, Device::Cpu)).transpose(0, 1);
        let e = std::panic::catch_unwind(|| unsafe { values(&strided) }.len()).unwrap_err();
        assert!(e.downcast_ref::<String>().unwrap().contains("contiguous: false"));
    }
}
