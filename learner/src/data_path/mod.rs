//! The learner's data paths: how what the actors send becomes the algorithm's updates. The
//! shell (`crate::shell`) runs one loop for every algorithm and asks its data path for what
//! differs: how input is taken in, what work is owed, which weights go out with which version,
//! what the train.csv rows and the summary hold, and what the path's part of a checkpoint is.
//!
//! - `replay`: off-policy (DDPG and its variants, TD3, SAC, D4PG): transition batches into a
//!   replay buffer, updates at the replay ratio by backpressure, lockstep acknowledgements,
//!   Q_max, the algorithm's refresh, compatibility scores;
//! - `segments`: on-policy (A2C, PPO): segments of the current policy, freshness by policy
//!   version, one update per iteration once every actor's segment has arrived.

pub mod replay;
pub mod segments;

use crate::algorithms::Checkpointed;
use crate::checkpoint::DataPathState;
use crate::overestimation::Estimator;
use crate::shell::{Ending, Ports, Shell};
use anyhow::Result;
use cocrit_protocol::messages::EpisodeSummary;
use std::path::Path;

/// What the learner shell asks of a data path. The methods that get the shell may read and
/// change the loop's state (counters, the generator, the period's sums, the run log) and send
/// through its ports.
pub trait DataPath: Sized {
    /// The header of what the actors send on this path.
    type Input: Copy;
    /// This path's `summary.json`.
    type Summary: serde::Serialize;

    /// The algorithm's checkpointed state (networks, optimizers, scalars).
    fn algorithm(&self) -> &dyn Checkpointed;
    fn algorithm_mut(&mut self) -> &mut dyn Checkpointed;

    /// The flat weights that the actors and the evaluator act with.
    fn weights(&mut self) -> &[f32];

    /// The version of the weights after `updates` updates.
    fn version(&self, updates: u64) -> u64;

    /// Whether the actors wait for a broadcast (it then wakes them).
    fn actors_wait_for_weights(&self) -> bool;

    /// The acknowledged sequence of the broadcast at the start (after the restore, if any),
    /// or None where no weights are owed yet.
    fn first_broadcast<X: Ports>(&self, shell: &Shell<X>, resumed: bool) -> Option<u32>;

    /// A snapshot, on the CPU, of what the overestimation probe compares the test episodes'
    /// returns with: the critic, or the value network.
    fn estimator(&self) -> Estimator;

    /// Whether the run writes compat.csv.
    fn scores_compatibility(&self) -> bool;

    /// What the path learns from an episode summary (the shell counts the episode).
    fn observe_episode(&mut self, _episode: &EpisodeSummary) {}

    /// The work the input so far is owed (an update, an acknowledgement); returns whether an
    /// update ran, so that the loop looks again before taking more input.
    fn work<X: Ports<Input = Self::Input>>(&mut self, shell: &mut Shell<X>) -> Result<bool>;

    /// Takes the input that has arrived; returns whether any did.
    fn ingest<X: Ports<Input = Self::Input>>(&mut self, shell: &mut Shell<X>) -> Result<bool>;

    /// What the path adds to an evaluation request just sent (compatibility scores).
    fn after_eval_request<X: Ports>(&mut self, _shell: &mut Shell<X>) -> Result<()> {
        Ok(())
    }

    /// Writes the train.csv row of the logging period that ends now (the shell's period sums
    /// are reset after it) and resets the path's own sums.
    fn log_period<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()>;

    /// Installs a checkpoint's data path state, checking it fits this run first.
    fn restore(&mut self, state: DataPathState) -> Result<()>;

    /// The figures of the path's state that `resumes.jsonl` records at a resume.
    fn resume_record(&self) -> serde_json::Map<String, serde_json::Value>;

    /// Lends the path's state to a checkpoint being written; [`Self::return_state`] gives it
    /// back (whether or not the write succeeded).
    fn lend_state(&mut self) -> DataPathState;
    fn return_state(&mut self, state: DataPathState);

    /// Writes what the path leaves besides the networks into the run's `networks` folder.
    fn save_data(&self, dir: &Path) -> Result<()>;

    /// Why the run must stop now, where its numbers have gone non-finite; None while it may
    /// go on (the default).
    fn stopped_because(&self) -> Option<String> {
        None
    }

    /// Whether the weights the actors act with are finite, looked at before each evaluation
    /// (at `env_steps`); a path that finds them not says so in [`Self::stopped_because`]. True
    /// by default.
    fn weights_finite(&mut self, _env_steps: u64) -> bool {
        true
    }

    /// The run's summary.
    fn summary<X: Ports>(&self, shell: &Shell<X>, ending: &Ending) -> Self::Summary;
}
