//! The overestimation probe (Fig. 6-8 of the paper): at each evaluation, the critic's mean
//! Q(s, a) over the states and actions the test episodes visited against the mean of their
//! discounted returns-to-go, and over the run, how often and by how much the mean Q exceeded
//! the maximum mean discounted return.

use crate::networks::CriticNet;
use tch::{Kind, Tensor};

/// One evaluation's comparison.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Probe {
    pub mean_q: f64,
    pub mean_discounted_return: f64,
    /// (mean_q - mean_discounted_return) / |mean_discounted_return|.
    pub overestimation_ratio: f64,
}

impl Probe {
    pub fn new(mean_q: f64, mean_discounted_return: f64) -> Self {
        Self { mean_q, mean_discounted_return, overestimation_ratio: (mean_q - mean_discounted_return) / mean_discounted_return.abs() }
    }

    /// Evaluates `critic` on probe rows `[obs, action, R_t]`; None for an empty probe.
    pub fn measure(critic: &CriticNet, rows: &[f32], obs_dim: usize, act_dim: usize) -> Option<Self> {
        let width = obs_dim + act_dim + 1;
        let n = rows.len() / width;
        if n == 0 {
            return None;
        }
        let table = Tensor::from_slice(rows).view([n as i64, width as i64]);
        let obs = table.narrow(1, 0, obs_dim as i64);
        let action = table.narrow(1, obs_dim as i64, act_dim as i64);
        let returns = table.narrow(1, (obs_dim + act_dim) as i64, 1);
        let q = tch::no_grad(|| critic.forward(&obs, &action));
        Some(Self::new(q.mean(Kind::Double).double_value(&[]), returns.mean(Kind::Double).double_value(&[])))
    }
}

/// The run's history of probes.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Overestimation {
    probes: Vec<Probe>,
    above_max_so_far: usize,
}

impl Overestimation {
    pub fn record(&mut self, probe: Probe) {
        let max_return = self.probes.iter().chain(std::iter::once(&probe)).map(|p| p.mean_discounted_return).fold(f64::NEG_INFINITY, f64::max);
        if probe.mean_q > max_return {
            self.above_max_so_far += 1;
        }
        self.probes.push(probe);
    }

    /// Share of evaluations whose mean Q exceeded the maximum mean discounted return so far.
    pub fn share_above_max(&self) -> f64 {
        if self.probes.is_empty() { f64::NAN } else { self.above_max_so_far as f64 / self.probes.len() as f64 }
    }

    /// How far, in percent, the peak mean Q lies above the run's maximum mean discounted
    /// return (negative if it never reached it).
    pub fn peak_excess_pct(&self) -> f64 {
        let peak_q = self.probes.iter().map(|p| p.mean_q).fold(f64::NEG_INFINITY, f64::max);
        let max_return = self.probes.iter().map(|p| p.mean_discounted_return).fold(f64::NEG_INFINITY, f64::max);
        if self.probes.is_empty() { f64::NAN } else { 100.0 * (peak_q - max_return) / max_return.abs() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::NetworkInit;
    use tch::Device;

    #[test]
    fn ratio_closed_form() {
        let p = Probe::new(12.0, 10.0);
        assert!((p.overestimation_ratio - 0.2).abs() < 1e-12);
        let n = Probe::new(-8.0, -10.0);
        assert!((n.overestimation_ratio - 0.2).abs() < 1e-12, "negative returns divide by |R|");
    }

    #[test]
    fn measure_on_a_hand_made_batch_equals_the_closed_form() {
        tch::manual_seed(9);
        let critic = CriticNet::new(Device::Cpu, 2, 1, 8, NetworkInit::Pytorch);
        let rows = [0.1f32, 0.2, 0.3, 4.0, -0.5, 0.0, 1.0, 6.0, 0.9, -0.9, -1.0, 2.0];
        let obs = Tensor::from_slice(&[0.1f32, 0.2, -0.5, 0.0, 0.9, -0.9]).view([3, 2]);
        let act = Tensor::from_slice(&[0.3f32, 1.0, -1.0]).view([3, 1]);
        let q = Vec::<f32>::try_from(critic.forward(&obs, &act).flatten(0, -1)).unwrap();
        let mean_q = q.iter().map(|&v| f64::from(v)).sum::<f64>() / 3.0;
        let p = Probe::measure(&critic, &rows, 2, 1).unwrap();
        assert!((p.mean_q - mean_q).abs() < 1e-6);
        assert!((p.mean_discounted_return - 4.0).abs() < 1e-12);
        assert!((p.overestimation_ratio - (mean_q - 4.0) / 4.0).abs() < 1e-6);
        assert!(Probe::measure(&critic, &[], 2, 1).is_none());
    }

    #[test]
    fn share_and_peak_over_a_run() {
        let mut o = Overestimation::default();
        o.record(Probe::new(5.0, 4.0)); // above max so far (4)
        o.record(Probe::new(9.0, 10.0)); // below max so far (10)
        o.record(Probe::new(11.5, 6.0)); // above max so far (10)
        o.record(Probe::new(8.0, 7.0)); // below
        assert_eq!(o.share_above_max(), 0.5);
        assert!((o.peak_excess_pct() - 15.0).abs() < 1e-9);
    }
}
