//! `cocrit-learner`: the learner process of the run in `--run-dir` (started by the launcher,
//! which has written the resolved `config.toml` there).

use anyhow::Result;
use clap::Parser;
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "The cocrit learner process")]
struct Args {
    /// Run directory holding the resolved config.toml; metrics are written there.
    #[arg(long)]
    run_dir: PathBuf,
    /// Learner epoch: 1 at the first start, one more at every restart.
    #[arg(long, default_value_t = 1)]
    epoch: u32,
    /// Continue from the run's newest valid checkpoint.
    #[arg(long)]
    resume: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    cocrit_protocol::logging::init();
    cocrit_protocol::shm_fault::install().map_err(anyhow::Error::msg)?;
    let _span = tracing::info_span!("learner").entered();
    let config = cocrit_learner::config_file::load(&args.run_dir.join("config.toml"))?.config;
    config.validate()?;
    cocrit_learner::shell::run(&args.run_dir, &config, args.epoch, args.resume)
}
