//! The diagonal Gaussian policy of the on-policy methods (A2C, PPO), whose log standard
//! deviation is a parameter of its own rather than an output: log-densities and entropy.

use tch::{Kind, Tensor};

/// ln(2 pi) / 2.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// log N(action; mean, diag(exp(log_std))^2) per row, [rows, 1]: sum over dimensions of
/// -((a - mean) / std)^2 / 2 - log std - ln(2 pi) / 2. `mean` and `action` are [rows, act],
/// `log_std` [act].
pub fn log_prob(mean: &Tensor, log_std: &Tensor, action: &Tensor) -> Tensor {
    let z = (action - mean) * (-log_std).exp();
    (z.square() * -0.5 - log_std - HALF_LN_2PI).sum_dim_intlist([1i64].as_slice(), true, Kind::Float)
}

/// The Gaussian's entropy, the same for every state: sum over dimensions of
/// log std + (1 + ln(2 pi)) / 2; a 0-dim tensor.
pub fn entropy(log_std: &Tensor) -> Tensor {
    (log_std + 0.5 + HALF_LN_2PI).sum(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn log_density_and_entropy_against_their_closed_forms() {
        // One dimension: N(1, 0.5^2) at 2 is ln(1 / (0.5 sqrt(2 pi))) - 2.
        let mean = Tensor::from_slice(&[1.0f32, 0.0]).view([1, 2]);
        let log_std = Tensor::from_slice(&[0.5f32.ln(), 0.0]);
        let action = Tensor::from_slice(&[2.0f32, 0.0]).view([1, 2]);
        let expected = (1.0 / (0.5 * (2.0 * std::f64::consts::PI).sqrt())).ln() - 2.0 + (1.0 / (2.0 * std::f64::consts::PI).sqrt()).ln();
        assert!((log_prob(&mean, &log_std, &action).double_value(&[0, 0]) - expected).abs() < 1e-5);
        // Entropy of N(mu, s^2) is ln(s sqrt(2 pi e)) per dimension.
        let e = entropy(&log_std).double_value(&[]);
        let closed = (0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).sqrt()).ln() + (2.0 * std::f64::consts::PI * std::f64::consts::E).sqrt().ln();
        assert!((e - closed).abs() < 1e-5, "{e} vs {closed}");
    }

    #[test]
    fn the_density_integrates_to_one_and_its_entropy_is_minus_its_mean_log() {
        // A numeric integral over a fine grid in one dimension.
        let (lo, hi, n) = (-12.0, 14.0, 200_001i64);
        let grid = Tensor::linspace(lo, hi, n, (Kind::Double, Device::Cpu)).view([n, 1]);
        let (mean, log_std) = (Tensor::from_slice(&[1.0f64]).view([1, 1]), Tensor::from_slice(&[0.7f64]));
        let log_p = log_prob(&mean, &log_std, &grid);
        let dx = (hi - lo) / (n - 1) as f64;
        let mass = log_p.exp().sum(Kind::Double).double_value(&[]) * dx;
        assert!((mass - 1.0).abs() < 1e-6, "mass {mass}");
        let minus_mean_log = -(log_p.exp() * &log_p).sum(Kind::Double).double_value(&[]) * dx;
        assert!((minus_mean_log - entropy(&log_std).double_value(&[])).abs() < 1e-6);
    }
}
