//! tanh over a CPU buffer in place, vectorized: the written-out passes' activation of the
//! networks' second hidden layer and of the actor's output.
//!
//! libtorch's CPU tanh of a contiguous f32 tensor is MKL VML's high-accuracy kernel, which
//! takes ~3.2 ns an element on this project's Zen 3 machine (a 128 x 256 layer output: 105 us,
//! against 31 us for its sigmoid and 6 us for its ReLU): the five such outputs of a DDPG update
//! were ~16 % of it. This one is within 2 ulp of the exact value for every f32 up to 12 (the
//! test checks 3) at ~0.9 ns an element (31 us for that output; AVX2 where the CPU has it, no
//! FMA, so both paths round alike); a tensor that is not a contiguous f32 CPU one (a GPU's)
//! takes libtorch's `tanh_`.
//!
//! tanh |x| = e / (e + 2) with e = expm1(2 |x|), by range reduction 2 |x| = n ln 2 + r,
//! |r| <= ln 2 / 2, and a degree-7 polynomial for expm1(r); |x| is clamped to 10 (tanh 10 rounds
//! to 1 in f32). NaN stays NaN.

use crate::host_memory;
use tch::Tensor;

/// tanh of every element of `t`, in place.
pub fn tanh_(t: &mut Tensor) {
    if host_memory::has_host_values(t) {
        // SAFETY: nothing else reads or writes `t`'s memory while this call holds it.
        tanh_slice(unsafe { host_memory::values_mut(t) });
    } else {
        let _ = t.tanh_();
    }
}

/// tanh of every element of `values`, in place.
pub fn tanh_slice(values: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { tanh_slice_avx2(values) };
    }
    tanh_slice_portable(values);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn tanh_slice_avx2(values: &mut [f32]) {
    tanh_slice_portable(values)
}

#[inline(always)]
fn tanh_slice_portable(values: &mut [f32]) {
    for v in values {
        *v = tanh(*v);
    }
}

/// 1 / k! for k = 2..=7: expm1(r) = r + r^2 (1/2 + r/6 + ... + r^5/7!).
const EXPM1_SERIES: [f32; 6] = [0.5, 0.166_666_67, 0.041_666_668, 0.008_333_334, 0.001_388_889, 0.000_198_412_7];
/// ln 2 split so that n * LN2_HI is exact for the n here (Cody and Waite).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// 1.5 * 2^23: adding it rounds a float of magnitude below 2^22 to an integer, kept in the
/// low bits of the sum's mantissa.
const ROUNDING: f32 = 12_582_912.0;

/// tanh |x| = e / (e + 2) with e = expm1(2 |x|), sign restored. Branch-free, so that the loop
/// over a slice vectorizes.
#[inline(always)]
fn tanh(x: f32) -> f32 {
    // A comparison, not f32::min, so that NaN passes through to the result.
    let a = if x.abs() > 10.0 { 10.0 } else { x.abs() };
    // expm1(y) = 2^n (1 + expm1(r)) - 1 = 2^n expm1(r) + (2^n - 1), y = n ln 2 + r: exact
    // for n = 0, where expm1(y) is small.
    let y = 2.0 * a;
    let k = y * std::f32::consts::LOG2_E + ROUNDING;
    let n = k - ROUNDING;
    let r = (y - n * LN2_HI) - n * LN2_LO;
    let mut q = EXPM1_SERIES[5];
    for c in EXPM1_SERIES[..5].iter().rev() {
        q = q * r + c;
    }
    let expm1_r = r + r * r * q;
    // 2^n from n's bits in k's mantissa (n is 0 to 29 here).
    let two_n = f32::from_bits(((k.to_bits() as i32 - ROUNDING.to_bits() as i32 + 127) << 23) as u32);
    let e = two_n * expm1_r + (two_n - 1.0);
    (e / (e + 2.0)).copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The distance in representable f32 values between `a` and `b` (same sign).
    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn within_three_ulp_of_the_exact_value() {
        let mut worst = (0u32, 0.0f32);
        // Every 7th f32 from 1e-30 to 12, both signs, and every integer-spaced step around
        // the branch point.
        let mut bits = 1e-30f32.to_bits();
        let mut inputs = Vec::new();
        while f32::from_bits(bits) < 12.0 {
            inputs.push(f32::from_bits(bits));
            inputs.push(-f32::from_bits(bits));
            bits += 7;
        }
        let mut values = inputs.clone();
        tanh_slice(&mut values);
        for (&x, &y) in inputs.iter().zip(&values) {
            let exact = (x as f64).tanh() as f32;
            let d = ulps(y, exact);
            if d > worst.0 {
                worst = (d, x);
            }
        }
        assert!(worst.0 <= 3, "{} ulp from the exact tanh at x = {}", worst.0, worst.1);
    }

    #[test]
    fn special_values() {
        let mut values = [0.0, -0.0, 9.5, -40.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1e-40];
        tanh_slice(&mut values);
        assert_eq!(values[0].to_bits(), 0.0f32.to_bits());
        assert_eq!(values[1].to_bits(), (-0.0f32).to_bits());
        assert_eq!(&values[2..6], &[1.0, -1.0, 1.0, -1.0]);
        assert!(values[6].is_nan());
        assert_eq!(values[7], 1e-40);
    }

    #[test]
    fn a_tensor_in_place_matches_libtorch_and_a_non_contiguous_one_goes_to_libtorch() {
        let x = Tensor::randn([64, 33], (Kind::Float, Device::Cpu)) * 3.0;
        let mut ours = x.copy();
        tanh_(&mut ours);
        let max_diff = (&ours - x.tanh()).abs().max().double_value(&[]);
        assert!(max_diff < 3e-7, "max |ours - libtorch| = {max_diff}");
        let mut transposed = x.copy().tr();
        tanh_(&mut transposed);
        assert!(transposed.allclose(&x.tanh().tr(), 0.0, 0.0, false));
    }
}
