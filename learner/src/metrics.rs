//! What a run leaves in its run dir besides its config: `evals.csv` (one row per evaluation),
//! `train.csv` (one row per logging period) and `summary.json`, the same figures as TensorBoard
//! scalars (`tb/`, `crate::tensorboard`), plus the terminal progress bar or, when stderr is not
//! a terminal, plain tracing lines.

use crate::tensorboard::{self, EventWriter};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::fs::File;
use std::io::IsTerminal;
use std::path::Path;

/// One row of evals.csv.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct EvalRow {
    pub env_steps: u64,
    pub updates: u64,
    pub mean_return: f64,
    pub std_return: f64,
    pub episodes: u32,
    /// The critic's mean Q(s, a) over the states and actions of the test episodes with a full
    /// horizon (every state of an episode that reached a terminal state; of a cut one, those at
    /// least h steps before the cut, gamma^h < 1 %).
    pub mean_q: f64,
    /// Mean discounted return-to-go of those states.
    pub mean_discounted_return: f64,
    /// (mean_q - mean_discounted_return) / |mean_discounted_return|.
    pub overestimation_ratio: f64,
}

impl EvalRow {
    /// The column names, in the order serde writes them.
    pub const COLUMNS: [&'static str; 8] =
        ["env_steps", "updates", "mean_return", "std_return", "episodes", "mean_q", "mean_discounted_return", "overestimation_ratio"];
}

/// One row of train.csv: averages over the logging period that ends at `env_steps`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrainRow {
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    pub env_steps_per_s: f64,
    pub updates_per_s: f64,
    /// Mean over ingested batches of (learner version - batch policy version), in updates.
    pub policy_lag: f64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
    pub replay_size: usize,
    pub episodes: u64,
    /// Mean return of the training episodes that ended in the period (noisy actions).
    pub train_return: f64,
    pub rejected_transitions: u64,
    /// Compatible critic baseline (mean energy over the buffer); NaN for other variants.
    pub baseline: f64,
    /// Rate statistics over the period's updates, of the rows that get rates (every row, or
    /// those not from the warm-up; per element with `elementwise`). NaN without the
    /// compatible critic or while there is no baseline.
    pub rate_mean: f64,
    pub rate_min: f64,
    pub rate_max: f64,
    /// Mean share of a batch's rates at 1 - lambda, and at 1 + lambda.
    pub rate_clipped_low: f64,
    pub rate_clipped_high: f64,
    /// Mean share of the sampled critic batches' rows that came from the warm-up (NaN without
    /// updates in the period).
    pub warmup_share: f64,
    /// Q_max (inf until the first episode ends).
    pub q_max: f64,
    /// Mean share of a batch's TD targets clipped to Q_max.
    pub target_clipped_share: f64,
    /// SAC's entropy temperature at the end of the period; NaN for the other algorithms.
    pub alpha: f64,
}

/// One row of an on-policy run's train.csv (A2C, PPO): averages over the logging period that
/// ends at `env_steps`, of its iterations (one update over one rollout each).
#[derive(Debug, Clone, Default, Serialize)]
pub struct OnPolicyTrainRow {
    pub env_steps: u64,
    /// Iterations so far (the weights the actors act with are version `updates + 1`).
    pub updates: u64,
    /// Gradient steps so far (PPO: epochs x minibatches per iteration; A2C: one).
    pub gradient_steps: u64,
    pub wall_s: f64,
    pub env_steps_per_s: f64,
    pub updates_per_s: f64,
    /// Mean over the period's fresh segments of (learner version - segment version).
    pub policy_lag: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    /// The policy's entropy after each iteration.
    pub entropy: f64,
    /// PPO's approximate KL divergence from the acting policy and share of clipped ratios
    /// (NaN for A2C).
    pub approx_kl: f64,
    pub clip_fraction: f64,
    /// The gradient's global norm before the clip, at each iteration's last step.
    pub grad_norm: f64,
    /// Mean V(s) of the rollouts' states, as the actors computed it.
    pub mean_value: f64,
    pub episodes: u64,
    /// Mean return of the training episodes that ended in the period (sampled actions).
    pub train_return: f64,
    /// Steps of refused segments (stale or invalid) so far.
    pub rejected_steps: u64,
    /// Share of the actors' time in the period spent waiting for new weights.
    pub actor_waiting_share: f64,
}

/// One row of compat.csv: the actor-critic compatibility scores at an evaluation.
#[derive(Debug, Clone)]
pub struct CompatRow {
    pub env_steps: u64,
    pub updates: u64,
    pub samples: usize,
    pub seconds: f64,
    pub scores: crate::compat::Scores,
}

impl CompatRow {
    fn header() -> Vec<String> {
        let mut h: Vec<String> = ["env_steps", "updates", "samples", "seconds", "cka", "nbs"].map(String::from).to_vec();
        for index in ["cka", "nbs"] {
            for a in 1..=3 {
                for c in 1..=3 {
                    h.push(format!("{index}_actor{a}_critic{c}"));
                }
            }
        }
        h
    }

    fn record(&self) -> Vec<String> {
        let s = &self.scores;
        let mut r = vec![self.env_steps.to_string(), self.updates.to_string(), self.samples.to_string(), self.seconds.to_string(), s.cka.to_string(), s.nbs.to_string()];
        for pairs in [&s.cka_pairs, &s.nbs_pairs] {
            r.extend(pairs.iter().flatten().map(|v| v.to_string()));
        }
        r
    }
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub env: String,
    pub algo: String,
    pub seed: u64,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Actors on the learner's host.
    pub actors: usize,
    /// Actors on other hosts that sent transitions (through the gateway, `--listen`), and the
    /// env steps of theirs in `env_steps`; both since the learner process last (re)started
    /// (`gateway.json` counts the whole run's).
    pub remote_actors: usize,
    pub remote_env_steps: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub wall_s: f64,
    pub best_mean_test_return: f64,
    pub final_mean_test_return: f64,
    pub evaluations: usize,
    pub env_steps_per_s: f64,
    pub updates_per_s: f64,
    /// updates/s counting only the time spent in updates (the learner's own ceiling).
    pub updates_per_update_s: f64,
    /// updates/s from the first to the last update (warm-up and final evaluation excluded):
    /// against `updates_per_update_s` it gives the cost of ingesting, broadcasting and the rest.
    pub training_updates_per_s: f64,
    pub mean_policy_lag: f64,
    /// Transition batches acted with learner weights (policy version > 0), not warm-up.
    pub batches_from_learned_policy: u64,
    pub rejected_transitions: u64,
    pub actor_restarts: u64,
    pub evaluator_restarts: u64,
    /// Learner processes restarted by the launcher after a crash (each resumes a checkpoint).
    pub learner_restarts: u64,
    /// Dead iceoryx2 nodes of the run (killed processes) found and removed by the launcher.
    pub dead_nodes_cleaned: u64,
    /// Training episodes (of this learner process) that ended in a physics blow-up.
    pub blown_up_episodes: u64,
    pub learner_epoch: u32,
    pub checkpoints_written: u64,
    pub mean_checkpoint_s: f64,
    /// Mean time to flatten and publish the actor's weights once, in microseconds.
    pub mean_broadcast_us: f64,
    pub broadcasts: u64,
    /// False when the run was stopped (SIGINT/SIGTERM, or by `stopped_because`) before its step budget.
    pub completed: bool,
    /// Why the learner stopped the run before its step budget (its losses went non-finite);
    /// null otherwise.
    pub stopped_because: Option<String>,
    /// Final Q_max (null while infinite).
    pub q_max: f64,
    /// Share of the evaluations after the first update whose mean Q exceeded the maximum mean
    /// discounted return so far.
    pub overestimation_share_above_max: f64,
    /// Peak mean Q (evaluations after the first update) above the maximum mean discounted
    /// return, in percent.
    pub overestimation_peak_excess_pct: f64,
    pub baseline_recomputations: u64,
    /// Share of the run's wall time spent recomputing the compatible critic's baseline.
    pub baseline_share_of_time: f64,
    pub mean_baseline_ms: f64,
    /// Last actor-critic compatibility scores (null when turned off).
    pub cka: f64,
    pub nbs: f64,
    /// Share of the run's wall time spent computing compatibility scores.
    pub compat_share_of_time: f64,
    pub mean_compat_s: f64,
}

/// What the terminal shows of a train.csv row.
struct Progress {
    env_steps: u64,
    updates: u64,
    env_steps_per_s: f64,
    updates_per_s: f64,
    policy_lag: f64,
    /// The loss to show, by name.
    loss: (&'static str, f64),
}

/// The CSV files of a run, its TensorBoard events and its terminal output.
pub struct RunLog {
    evals: csv::Writer<File>,
    train: csv::Writer<File>,
    compat: Option<csv::Writer<File>>,
    tensorboard: Option<EventWriter>,
    progress: Option<ProgressBar>,
    total_steps: u64,
}

/// The time left at the recent rate: "~3 h 10 min".
fn eta(total_steps: u64, env_steps: u64, env_steps_per_s: f64) -> String {
    if env_steps_per_s > 0.0 && env_steps_per_s.is_finite() {
        format!("~{}", cocrit_protocol::logging::human_duration(total_steps.saturating_sub(env_steps) as f64 / env_steps_per_s))
    } else {
        "-".into()
    }
}

impl RunLog {
    /// Creates the run's CSV files (and, with `tensorboard`, its event file) afresh.
    pub fn create(run_dir: &Path, total_steps: u64, with_compat: bool, tensorboard: bool) -> Result<Self> {
        let open = |name: &str| -> Result<csv::Writer<File>> {
            let path = run_dir.join(name);
            let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            Ok(csv::Writer::from_writer(file))
        };
        let compat = if with_compat {
            let mut w = open("compat.csv")?;
            w.write_record(CompatRow::header())?;
            Some(w)
        } else {
            None
        };
        let events = tensorboard.then(|| EventWriter::create(run_dir)).transpose()?;
        Ok(Self::create_with(open("evals.csv")?, open("train.csv")?, compat, events, total_steps))
    }

    fn create_with(evals: csv::Writer<File>, train: csv::Writer<File>, compat: Option<csv::Writer<File>>, tensorboard: Option<EventWriter>, total_steps: u64) -> Self {
        let progress = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(total_steps);
            bar.set_style(
                ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps, ~{eta} left {msg}")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            bar
        });
        Self { evals, train, compat, tensorboard, progress, total_steps }
    }

    pub fn compat(&mut self, row: &CompatRow) -> Result<()> {
        if let Some(w) = &mut self.compat {
            w.write_record(row.record())?;
            w.flush()?;
        }
        if let Some(events) = &mut self.tensorboard {
            let figures: Vec<(String, f64)> = CompatRow::header().into_iter().zip(row.record()).skip(1).filter_map(|(name, value)| Some((name, value.parse().ok()?))).collect();
            events.scalars("compat", row.env_steps, &figures)?;
        }
        Ok(())
    }

    /// Reopens the files of a run resumed from a checkpoint at `env_steps`: evals.csv is
    /// rewritten from the checkpoint's history, train.csv and compat.csv keep their rows up to
    /// the checkpoint, so the curves continue without a duplicate or missing row.
    pub fn resume(run_dir: &Path, total_steps: u64, with_compat: bool, tensorboard: bool, env_steps: u64, evals: &[EvalRow]) -> Result<Self> {
        let mut writer = csv::Writer::from_path(run_dir.join("evals.csv"))?;
        if evals.is_empty() {
            writer.write_record(EvalRow::COLUMNS)?;
        }
        for row in evals {
            writer.serialize(row)?;
        }
        writer.flush()?;
        keep_rows_up_to(&run_dir.join("train.csv"), env_steps)?;
        if with_compat {
            keep_rows_up_to(&run_dir.join("compat.csv"), env_steps)?;
        }
        let append = |name: &str| -> Result<csv::Writer<File>> {
            let path = run_dir.join(name);
            let file = std::fs::OpenOptions::new().create(true).append(true).open(&path).with_context(|| format!("opening {}", path.display()))?;
            Ok(csv::WriterBuilder::new().has_headers(false).from_writer(file))
        };
        let events = tensorboard.then(|| EventWriter::resume(run_dir, env_steps)).transpose()?;
        let log = Self::create_with(append("evals.csv")?, append("train.csv")?, if with_compat { Some(append("compat.csv")?) } else { None }, events, total_steps);
        if let Some(bar) = &log.progress {
            bar.set_position(env_steps);
            // The time left from the rate of this run's steps, not of the jump to the checkpoint.
            bar.reset_eta();
        }
        Ok(log)
    }

    pub fn eval(&mut self, row: &EvalRow) -> Result<()> {
        self.evals.serialize(row)?;
        self.evals.flush()?;
        if let Some(events) = &mut self.tensorboard {
            events.scalars("eval", row.env_steps, &tensorboard::figures(row))?;
        }
        match &self.progress {
            Some(bar) => bar.println(format!("eval at {} steps: mean test return {:.1} +- {:.1}", row.env_steps, row.mean_return, row.std_return)),
            None => tracing::info!(env_steps = row.env_steps, mean_return = row.mean_return, std_return = row.std_return, "evaluation"),
        }
        Ok(())
    }

    pub fn train(&mut self, row: &TrainRow, last_test_return: Option<f64>) -> Result<()> {
        let progress = Progress { env_steps: row.env_steps, updates: row.updates, env_steps_per_s: row.env_steps_per_s, updates_per_s: row.updates_per_s, policy_lag: row.policy_lag, loss: ("critic_loss", row.critic_loss) };
        self.train_record(row, progress, last_test_return)
    }

    pub fn on_policy_train(&mut self, row: &OnPolicyTrainRow, last_test_return: Option<f64>) -> Result<()> {
        let progress = Progress { env_steps: row.env_steps, updates: row.updates, env_steps_per_s: row.env_steps_per_s, updates_per_s: row.updates_per_s, policy_lag: row.policy_lag, loss: ("value_loss", row.value_loss) };
        self.train_record(row, progress, last_test_return)
    }

    /// Writes a train.csv row and shows its progress.
    fn train_record<R: Serialize>(&mut self, row: &R, p: Progress, last_test_return: Option<f64>) -> Result<()> {
        self.train.serialize(row)?;
        self.train.flush()?;
        if let Some(events) = &mut self.tensorboard {
            events.scalars("train", p.env_steps, &tensorboard::figures(row))?;
        }
        let last = last_test_return.map_or("-".to_string(), |r| format!("{r:.1}"));
        match &self.progress {
            Some(bar) => {
                bar.set_position(p.env_steps);
                bar.set_message(format!("{:.0} steps/s {:.0} upd/s lag {:.0} test {last}", p.env_steps_per_s, p.updates_per_s, p.policy_lag));
            }
            None => tracing::info!(
                env_steps = p.env_steps,
                updates = p.updates,
                env_steps_per_s = format!("{:.0}", p.env_steps_per_s),
                updates_per_s = format!("{:.0}", p.updates_per_s),
                policy_lag = format!("{:.1}", p.policy_lag),
                loss = format!("{}={:.4}", p.loss.0, p.loss.1),
                last_test_return = last,
                eta = eta(self.total_steps, p.env_steps, p.env_steps_per_s),
                "training"
            ),
        }
        Ok(())
    }

    /// Shows the run's progress bar (where it has one: stderr is a terminal) in `group`, one
    /// of several runs' bars, named `name`.
    pub fn show_in(&mut self, group: &indicatif::MultiProgress, name: &str) {
        if let Some(bar) = self.progress.take() {
            let bar = group.add(bar);
            bar.set_style(ProgressStyle::with_template("{prefix} [{bar:24}] {pos}/{len} steps, ~{eta} left {msg}").expect("a valid template").progress_chars("=> "));
            bar.set_prefix(name.to_string());
            self.progress = Some(bar);
        }
    }

    pub fn finish(&mut self) {
        if let Some(bar) = self.progress.take() {
            bar.finish_and_clear();
        }
    }
}

/// The env steps and env steps/s of a run's newest complete train.csv row (None before its
/// first): what a watcher of a running run reads without disturbing it.
pub fn newest_train_rate(run_dir: &Path) -> Option<(u64, f64)> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = File::open(run_dir.join("train.csv")).ok()?;
    let length = file.metadata().ok()?.len();
    file.seek(SeekFrom::Start(length.saturating_sub(8192))).ok()?;
    let mut tail = String::new();
    file.read_to_string(&mut tail).ok()?;
    let complete = &tail[..tail.rfind('\n')?];
    complete.lines().rev().find_map(|line| {
        let mut fields = line.split(',');
        let steps = fields.next()?.parse().ok()?;
        let rate = fields.nth(2)?.parse().ok()?;
        Some((steps, rate))
    })
}

/// `summary.json` of an on-policy run (A2C, PPO).
#[derive(Debug, Clone, Serialize)]
pub struct OnPolicySummary {
    pub env: String,
    pub algo: String,
    pub seed: u64,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub actors: usize,
    /// Steps of every segment received, refused ones included (the samples the run drew).
    pub env_steps: u64,
    /// Iterations: one update over one rollout each.
    pub updates: u64,
    pub gradient_steps: u64,
    pub episodes: u64,
    pub wall_s: f64,
    pub best_mean_test_return: f64,
    pub final_mean_test_return: f64,
    pub evaluations: usize,
    pub env_steps_per_s: f64,
    pub updates_per_s: f64,
    /// Gradient steps per second of time spent in updates (the learner's own ceiling).
    pub gradient_steps_per_update_s: f64,
    pub mean_policy_lag: f64,
    /// Segments trained on, and those refused as stale (made by an older policy version than
    /// `max_policy_lag` allows, or by a replaced learner's weights) or invalid, with their steps.
    pub fresh_segments: u64,
    pub stale_segments: u64,
    pub invalid_segments: u64,
    pub rejected_steps: u64,
    /// Share of the actors' time spent waiting for new weights after a segment.
    pub actor_waiting_share: f64,
    pub actor_restarts: u64,
    pub evaluator_restarts: u64,
    pub learner_restarts: u64,
    pub dead_nodes_cleaned: u64,
    pub blown_up_episodes: u64,
    pub learner_epoch: u32,
    pub checkpoints_written: u64,
    pub mean_broadcast_us: f64,
    pub broadcasts: u64,
    pub completed: bool,
    pub stopped_because: Option<String>,
    /// The probe with the value network: share of the evaluations after the first update whose
    /// mean V(s) exceeded the maximum mean discounted return so far, and the peak excess.
    pub overestimation_share_above_max: f64,
    pub overestimation_peak_excess_pct: f64,
}

/// Writes `summary.json` atomically (temp file, then rename).
pub fn write_summary<S: Serialize>(run_dir: &Path, summary: &S) -> Result<()> {
    let tmp = run_dir.join("summary.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(summary)? + "\n").with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, run_dir.join("summary.json")).context("renaming summary.json")?;
    Ok(())
}

/// Restart counts the launcher keeps in `supervisor.json` (absent: none).
#[derive(Debug, Default, Clone, Copy, serde::Deserialize)]
pub struct SupervisorCounts {
    #[serde(default)]
    pub actor_restarts: u64,
    #[serde(default)]
    pub evaluator_restarts: u64,
    #[serde(default)]
    pub learner_restarts: u64,
    #[serde(default)]
    pub dead_nodes_cleaned: u64,
}

impl SupervisorCounts {
    pub fn read(run_dir: &Path) -> Self {
        std::fs::read_to_string(run_dir.join("supervisor.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }
}

/// Rewrites a CSV file keeping its header and the rows whose first column (env_steps) is at
/// most `env_steps`. A missing file is left missing.
fn keep_rows_up_to(path: &Path, env_steps: u64) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let mut reader = csv::Reader::from_path(path)?;
    let header = reader.headers()?.clone();
    let rows: Vec<csv::StringRecord> = reader
        .records()
        .filter_map(|r| r.ok())
        .filter(|r| r.get(0).and_then(|v| v.parse::<u64>().ok()).is_some_and(|v| v <= env_steps))
        .collect();
    let tmp = path.with_extension("csv.tmp");
    let mut writer = csv::Writer::from_path(&tmp)?;
    writer.write_record(&header)?;
    for r in &rows {
        writer.write_record(r)?;
    }
    writer.flush()?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_left_follows_the_recent_rate() {
        assert_eq!(eta(2_000_000, 100_000, 1000.0), "~31 min");
        assert_eq!(eta(2_000_000, 0, 175.0), "~3 h 10 min");
        assert_eq!((eta(1000, 0, 0.0), eta(1000, 0, f64::NAN)), ("-".to_string(), "-".to_string()), "no rate yet");
    }

    #[test]
    fn a_watcher_reads_the_newest_complete_train_row() {
        let dir = std::env::temp_dir().join(format!("cocrit-train-rate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(newest_train_rate(&dir), None);
        std::fs::write(dir.join("train.csv"), "env_steps,updates,wall_s,env_steps_per_s\n1000,0,1.5,666.5\n2000,990,4.0,400.0\n30").unwrap();
        assert_eq!(newest_train_rate(&dir), Some((2000, 400.0)), "a row being written is passed over");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
