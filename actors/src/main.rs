//! `cocrit-actor`: one training actor, or the evaluator, of the run in `--run-dir`.
//! Started by the launcher; reads the run's resolved `config.toml`.

use anyhow::{Context, Result};
use clap::Parser;
use cocrit_actors::training::ActorIdentity;
use cocrit_protocol::{RunConfig, RunNamespace};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "A cocrit actor process (training actor or evaluator)")]
struct Args {
    /// Run directory holding the resolved config.toml.
    #[arg(long)]
    run_dir: PathBuf,
    /// Index of this training actor (0-based).
    #[arg(long, conflicts_with = "evaluator")]
    actor_id: Option<u32>,
    /// How many times this actor was started before (the launcher counts restarts).
    #[arg(long, default_value_t = 0)]
    incarnation: u32,
    /// Run the evaluator instead of a training actor.
    #[arg(long)]
    evaluator: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    cocrit_protocol::logging::init();
    cocrit_protocol::shm_fault::install().map_err(anyhow::Error::msg)?;
    let config = RunConfig::from_file(&args.run_dir.join("config.toml"))?;
    let namespace = RunNamespace::for_run_dir(&args.run_dir).with_context(|| format!("run dir {}", args.run_dir.display()))?;
    if args.evaluator {
        let _span = tracing::info_span!("evaluator").entered();
        cocrit_actors::evaluator::run(&config, namespace)
    } else {
        let actor_id = args.actor_id.context("either --actor-id N or --evaluator is required")?;
        let _span = tracing::info_span!("actor", id = actor_id).entered();
        let id = ActorIdentity { actor_id, incarnation: args.incarnation };
        if config.run.algo.on_policy() {
            cocrit_actors::on_policy::run(&config, namespace, id).map(|_| ())
        } else {
            cocrit_actors::training::run(&config, namespace, id).map(|_| ())
        }
    }
}
