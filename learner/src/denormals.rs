//! Flush-to-zero for the learner's CPU arithmetic. Adam's moments of a gradient that is zero
//! (a ReLU unit that is off for a whole batch) decay geometrically (m by 0.9 a step) into the
//! subnormal range, where x86 arithmetic runs about 20x slower (a 74k-value `lerp_` over
//! subnormals: 645 us against 31 us, measured here); flushing them to zero changes values
//! below 1.2e-38 only. This is what PyTorch's `torch.set_flush_denormal(True)` does: FTZ and DAZ
//! in the calling thread's MXCSR, inherited by the threads it starts afterwards (libtorch's
//! intra-op pool among them), so it is called before the first tensor operation.

/// Sets flush-to-zero (results) and denormals-are-zero (inputs) for this thread's SSE/AVX
/// arithmetic and the threads it starts from now on. Returns whether the CPU has the mode
/// (x86_64 only; elsewhere nothing changes).
pub fn flush_to_zero() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // MXCSR bit 15: flush to zero; bit 6: denormals are zero.
        const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr and ldmxcsr read and write this thread's floating-point control
        // register through a local; setting FTZ and DAZ changes only how subnormal values
        // round (to zero), never memory.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= FTZ_DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly));
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hint::black_box;
    use tch::{Kind, Tensor};

    #[test]
    fn subnormal_results_and_inputs_become_zero_in_rust_and_in_libtorch() {
        // Each test runs on its own thread: the mode set here stays here.
        let subnormal = black_box(1e-39f32);
        assert!(subnormal > 0.0 && !subnormal.is_normal(), "the test's value starts subnormal");
        if !flush_to_zero() {
            return;
        }
        assert_eq!(black_box(1e-30f32) * black_box(1e-10f32), 0.0, "a subnormal product is flushed");
        assert_eq!(black_box(subnormal) * black_box(1.0f32), 0.0, "a subnormal input reads as zero");
        let t = Tensor::full([1000], 1e-3, (Kind::Float, tch::Device::Cpu));
        let decayed = Vec::<f32>::try_from(t * 1e-36).unwrap();
        assert!(decayed.iter().all(|&v| v == 0.0), "libtorch's kernels flush too: {}", decayed[0]);
        let normal = Vec::<f32>::try_from(Tensor::full([4], 1e-3, (Kind::Float, tch::Device::Cpu)) * 1e-30).unwrap();
        assert!(normal.iter().all(|&v| (v / 1e-33 - 1.0).abs() < 1e-5), "normal values are untouched: {normal:?}");
    }
}
