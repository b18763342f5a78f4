//! The overestimation probe (Fig. 6-8 of the paper): at each evaluation, the critic's mean
//! Q(s, a) (A2C's and PPO's: the value network's mean V(s)) over the states and actions the
//! test episodes visited (those with a full horizon, see the evaluator) against the mean of
//! their discounted returns-to-go, and over the run, how often and by how much the mean Q
//! exceeded the maximum mean discounted return.
//!
//! The run's figures count only evaluations after the first update: before it the critic is
//! its initialization (Q ~ 0), which sits above a negative return by construction and says
//! nothing about overestimation. Their returns still count in the maximum return so far.

use crate::networks::{CriticNet, ValueNet};
use tch::{Kind, Tensor};

/// What a probe sets against the returns: the critic's Q(s, a) of the off-policy methods, or
/// the value network's V(s) of A2C and PPO (the value of the state under the stochastic
/// policy, set against the returns of its mean action: the test episodes act
/// deterministically).
pub enum Estimator {
    Critic(CriticNet),
    Value(ValueNet),
}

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

    /// Evaluates `estimator` on probe rows `[obs, action, R_t]`; None for an empty probe.
    pub fn measure(estimator: &Estimator, rows: &[f32], obs_dim: usize, act_dim: usize) -> Option<Self> {
        let width = obs_dim + act_dim + 1;
        let n = rows.len() / width;
        if n == 0 {
            return None;
        }
        let table = Tensor::from_slice(rows).view([n as i64, width as i64]);
        let obs = table.narrow(1, 0, obs_dim as i64);
        let action = table.narrow(1, obs_dim as i64, act_dim as i64);
        let returns = table.narrow(1, (obs_dim + act_dim) as i64, 1);
        let q = tch::no_grad(|| match estimator {
            Estimator::Critic(critic) => critic.forward(&obs, &action),
            Estimator::Value(value) => value.forward(&obs),
        });
        Some(Self::new(q.mean(Kind::Double).double_value(&[]), returns.mean(Kind::Double).double_value(&[])))
    }
}

/// The run's probe figures so far.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Overestimation {
    /// Largest mean discounted return of any evaluation.
    max_return: f64,
    /// Largest mean Q of the evaluations after the first update.
    peak_q: f64,
    /// Evaluations after the first update.
    counted: usize,
    /// Those of them whose mean Q exceeded the maximum mean discounted return so far.
    above_max: usize,
}

impl Default for Overestimation {
    fn default() -> Self {
        Self { max_return: f64::NEG_INFINITY, peak_q: f64::NEG_INFINITY, counted: 0, above_max: 0 }
    }
}

impl Overestimation {
    /// Takes in the probe of an evaluation made after `updates` learner updates.
    pub fn record(&mut self, probe: Probe, updates: u64) {
        self.max_return = self.max_return.max(probe.mean_discounted_return);
        if updates == 0 {
            return;
        }
        self.counted += 1;
        self.peak_q = self.peak_q.max(probe.mean_q);
        if probe.mean_q > self.max_return {
            self.above_max += 1;
        }
    }

    /// Share of the evaluations after the first update whose mean Q exceeded the maximum mean
    /// discounted return so far (NaN without such evaluations).
    pub fn share_above_max(&self) -> f64 {
        if self.counted == 0 { f64::NAN } else { self.above_max as f64 / self.counted as f64 }
    }

    /// How far, in percent, the peak mean Q after the first update lies above the run's
    /// maximum mean discounted return (negative if it never reached it; NaN without such
    /// evaluations).
    pub fn peak_excess_pct(&self) -> f64 {
        if self.counted == 0 { f64::NAN } else { 100.0 * (self.peak_q - self.max_return) / self.max_return.abs() }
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
        let _generator = crate::test_generator::hold();
        tch::manual_seed(9);
        let critic = CriticNet::new(Device::Cpu, 2, 1, 8, NetworkInit::Pytorch);
        let rows = [0.1f32, 0.2, 0.3, 4.0, -0.5, 0.0, 1.0, 6.0, 0.9, -0.9, -1.0, 2.0];
        let obs = Tensor::from_slice(&[0.1f32, 0.2, -0.5, 0.0, 0.9, -0.9]).view([3, 2]);
        let act = Tensor::from_slice(&[0.3f32, 1.0, -1.0]).view([3, 1]);
        let q = Vec::<f32>::try_from(critic.forward(&obs, &act).flatten(0, -1)).unwrap();
        let mean_q = q.iter().map(|&v| f64::from(v)).sum::<f64>() / 3.0;
        let value = ValueNet::new(Device::Cpu, 2, 8, NetworkInit::Pytorch);
        let v = Vec::<f32>::try_from(value.forward(&obs).flatten(0, -1)).unwrap();
        let mean_v = v.iter().map(|&x| f64::from(x)).sum::<f64>() / 3.0;
        let critic = Estimator::Critic(critic);
        let p = Probe::measure(&critic, &rows, 2, 1).unwrap();
        assert!((p.mean_q - mean_q).abs() < 1e-6);
        assert!((p.mean_discounted_return - 4.0).abs() < 1e-12);
        assert!((p.overestimation_ratio - (mean_q - 4.0) / 4.0).abs() < 1e-6);
        assert!(Probe::measure(&critic, &[], 2, 1).is_none());
        // The on-policy methods' probe: V(s) of the same states, the actions unread.
        let p = Probe::measure(&Estimator::Value(value), &rows, 2, 1).unwrap();
        assert!((p.mean_q - mean_v).abs() < 1e-6 && (mean_v - mean_q).abs() > 1e-3);
        assert!((p.mean_discounted_return - 4.0).abs() < 1e-12);
    }

    #[test]
    fn share_and_peak_count_only_evaluations_after_the_first_update() {
        let mut o = Overestimation::default();
        // Before any update: Q of the initial critic above a negative return, and a peak.
        o.record(Probe::new(20.0, -50.0), 0);
        assert!(o.share_above_max().is_nan() && o.peak_excess_pct().is_nan(), "nothing counted yet");
        o.record(Probe::new(5.0, 4.0), 1000); // above max so far (4)
        o.record(Probe::new(9.0, 10.0), 2000); // below max so far (10)
        o.record(Probe::new(11.5, 6.0), 3000); // above max so far (10)
        o.record(Probe::new(8.0, 7.0), 4000); // below
        assert_eq!(o.share_above_max(), 0.5);
        assert!((o.peak_excess_pct() - 15.0).abs() < 1e-9);
    }

    #[test]
    fn returns_before_the_first_update_still_count_in_the_maximum() {
        let mut o = Overestimation::default();
        o.record(Probe::new(0.0, 30.0), 0);
        o.record(Probe::new(25.0, 10.0), 500);
        assert_eq!(o.share_above_max(), 0.0, "25 is below the best return so far, 30");
        assert!((o.peak_excess_pct() - 100.0 * (25.0 - 30.0) / 30.0).abs() < 1e-9);
    }
}
