//! The figures of every update (losses, mean Q, the share of targets clipped to Q_max, the
//! compatible critic's rate statistics) kept on tensors and read to the host once per log
//! period: each update writes one row of a table with one operation and reads nothing back.
//! The warm-up share is counted on the host while a batch is gathered and needs no tensor.

use crate::compatible::{RateFigures, RateStats};
use tch::{Device, Kind, Tensor};

/// Columns of a row: critic loss, actor loss, mean Q, clipped share, then the five rate figures.
const COLUMNS: i64 = 9;
/// Rows the table starts with; it doubles when a period holds more updates.
const INITIAL_ROWS: i64 = 1024;

/// One update's figures, as 0-dim tensors where they come from the networks.
#[derive(Debug)]
pub struct UpdateFigures {
    /// Critic loss of the last critic step.
    pub critic_loss: Tensor,
    pub actor_loss: Tensor,
    /// Mean Q(s, a) over the last critic batch.
    pub mean_q: Tensor,
    /// Share of the last critic batch's targets clipped to Q_max (None while there is no clip).
    pub target_clipped_share: Option<Tensor>,
    /// Rates of the last critic batch (compatible critic only, with a baseline).
    pub rates: Option<RateFigures>,
    /// Share of the last critic batch's rows that came from the warm-up.
    pub warmup_share: f64,
}

/// A log period's figures: means over its updates (rate figures: the mean of the batches'
/// means and shares, the extremes of their extremes, over the updates that had rates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodFigures {
    pub updates: u64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
    pub target_clipped_share: f64,
    /// NaN without updates.
    pub warmup_share: f64,
    pub rates: Option<RateStats>,
}

/// The figures of the updates since the last read, one table row per update.
#[derive(Debug)]
pub struct FigureLog {
    table: Tensor,
    rows: i64,
    warmup_share_sum: f64,
    zero: Tensor,
    nan: Tensor,
}

impl FigureLog {
    pub fn new(device: Device) -> Self {
        let scalar = |v: f64| Tensor::full([], v, (Kind::Float, device));
        Self { table: Tensor::zeros([INITIAL_ROWS, COLUMNS], (Kind::Float, device)), rows: 0, warmup_share_sum: 0.0, zero: scalar(0.0), nan: scalar(f64::NAN) }
    }

    /// Writes one update's row (no read from the device).
    pub fn record(&mut self, update: &UpdateFigures) {
        if self.rows == self.table.size()[0] {
            self.table = Tensor::cat(&[&self.table, &self.table.zeros_like()], 0);
        }
        let share = update.target_clipped_share.as_ref().unwrap_or(&self.zero);
        let mut row = vec![&update.critic_loss, &update.actor_loss, &update.mean_q, share];
        match &update.rates {
            Some(rates) => row.extend(rates.0.iter()),
            None => row.extend([&self.nan; 5]),
        }
        let _ = tch::no_grad(|| Tensor::stack_out(&self.table.get(self.rows), &row, 0));
        self.rows += 1;
        self.warmup_share_sum += update.warmup_share;
    }

    /// The period's figures, read with one copy to the host; starts the next period.
    pub fn read(&mut self) -> PeriodFigures {
        let rows = Vec::<f32>::try_from(self.table.narrow(0, 0, self.rows).flatten(0, -1).to_device(Device::Cpu)).expect("an f32 table");
        let updates = self.rows as u64;
        let n = updates.max(1) as f64;
        let column_mean = |c: usize| rows.chunks_exact(COLUMNS as usize).map(|r| f64::from(r[c])).sum::<f64>() / n;
        let rated: Vec<&[f32]> = rows.chunks_exact(COLUMNS as usize).filter(|r| !r[4].is_nan()).collect();
        let rates = (!rated.is_empty()).then(|| {
            let mean = |c: usize| rated.iter().map(|r| f64::from(r[c])).sum::<f64>() / rated.len() as f64;
            RateStats {
                mean: mean(4),
                min: rated.iter().map(|r| f64::from(r[5])).fold(f64::INFINITY, f64::min),
                max: rated.iter().map(|r| f64::from(r[6])).fold(f64::NEG_INFINITY, f64::max),
                clipped_low: mean(7),
                clipped_high: mean(8),
            }
        });
        let figures = PeriodFigures {
            updates,
            critic_loss: column_mean(0),
            actor_loss: column_mean(1),
            mean_q: column_mean(2),
            target_clipped_share: column_mean(3),
            warmup_share: if updates > 0 { self.warmup_share_sum / n } else { f64::NAN },
            rates,
        };
        self.rows = 0;
        self.warmup_share_sum = 0.0;
        figures
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(v: f64) -> Tensor {
        Tensor::from(v as f32)
    }

    fn update(k: usize, rates: bool) -> UpdateFigures {
        let x = k as f64;
        UpdateFigures {
            critic_loss: scalar(x),
            actor_loss: scalar(-x),
            mean_q: scalar(2.0 * x),
            target_clipped_share: k.is_multiple_of(2).then(|| scalar(0.5)),
            rates: rates.then(|| RateFigures([scalar(1.0 + 0.01 * x), scalar(0.3 + 0.001 * x), scalar(1.7 - 0.001 * x), scalar(0.25), scalar(0.75)])),
            warmup_share: 0.25,
        }
    }

    #[test]
    fn a_period_reads_the_means_and_extremes_of_its_updates_and_the_next_starts_empty() {
        let _generator = crate::test_generator::hold();
        let mut log = FigureLog::new(Device::Cpu);
        // More updates than the table starts with, a third of them without rates.
        let n = INITIAL_ROWS as usize + 500;
        for k in 0..n {
            log.record(&update(k, k % 3 != 0));
        }
        let p = log.read();
        let mean_k = (n - 1) as f64 / 2.0;
        assert_eq!(p.updates, n as u64);
        assert!((p.critic_loss - mean_k).abs() < 1e-6 * mean_k && (p.actor_loss + mean_k).abs() < 1e-6 * mean_k && (p.mean_q - 2.0 * mean_k).abs() < 1e-6 * mean_k);
        assert!((p.target_clipped_share - 0.25).abs() < 1e-9 && (p.warmup_share - 0.25).abs() < 1e-12);
        let rated: Vec<f64> = (0..n).filter(|k| k % 3 != 0).map(|k| k as f64).collect();
        let rates = p.rates.unwrap();
        let mean_rated = rated.iter().sum::<f64>() / rated.len() as f64;
        assert!((rates.mean - (1.0 + 0.01 * mean_rated)).abs() < 1e-5, "{rates:?}");
        assert!((rates.min - (0.3 + 0.001)).abs() < 1e-6 && (rates.max - (1.7 - 0.001)).abs() < 1e-6, "{rates:?}");
        assert_eq!((rates.clipped_low, rates.clipped_high), (0.25, 0.75));

        let empty = log.read();
        assert_eq!((empty.updates, empty.rates), (0, None));
        assert!(empty.warmup_share.is_nan());
        log.record(&update(3, false));
        assert_eq!((log.read().critic_loss, log.read().updates), (3.0, 0));
    }
}
