//! `cocrit-learner`: the learner process of the run in `--run-dir` (started by the launcher,
//! which has written the resolved `config.toml` there), or, with `--run-dir` given several
//! times, of a pack of runs trained together (`shell::pack`; its log goes to `--log`).

use anyhow::{Context, Result};
use cocrit_learner::shell::{CannotStart, Stopped};
use clap::Parser;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "The cocrit learner process")]
struct Args {
    /// Run directory holding the resolved config.toml; metrics are written there. Several: the
    /// runs of a pack, trained together in this one process.
    #[arg(long, required = true)]
    run_dir: Vec<PathBuf>,
    /// Where the copy of the log goes on a terminal [default: RUN_DIR/logs/learner.log]
    #[arg(long)]
    log: Option<PathBuf>,
    /// Learner epoch: 1 at the first start, one more at every restart.
    #[arg(long, default_value_t = 1)]
    epoch: u32,
    /// Continue from the run's newest valid checkpoint (refused without one; in a pack, a run
    /// without one starts afresh); without it, a run dir that has checkpoints is refused.
    #[arg(long)]
    resume: bool,
}

fn main() {
    let args = Args::parse();
    // On a terminal the launcher leaves the learner its stderr (for the progress bar): then the
    // log file gets the same lines, so that it holds the cause of a failure either way.
    let log = args.log.clone().unwrap_or_else(|| args.run_dir[0].join("logs").join("learner.log"));
    let copy = std::io::stderr().is_terminal().then_some(log.as_path());
    cocrit_protocol::logging::init_with_copy(copy);
    if let Err(e) = run(&args) {
        // One line, so that the launcher can quote it (`Error: ` starts what it looks for).
        let line = format!("Error: {e:#}");
        eprintln!("{line}");
        if copy.is_some() {
            let appended = std::fs::OpenOptions::new().append(true).open(&log).and_then(|mut f| writeln!(f, "{line}"));
            if let Err(write) = appended {
                eprintln!("(could not append it to {}: {write})", log.display());
            }
        }
        let refused = e.downcast_ref::<CannotStart>().is_some() || e.downcast_ref::<Stopped>().is_some() || disk_full(&e);
        std::process::exit(if refused { cocrit_protocol::restart::EXIT_REFUSED } else { 1 });
    }
}

/// A full disk (or quota): a restart would train up to the same checkpoint and fail there again.
fn disk_full(e: &anyhow::Error) -> bool {
    let io_full = e.chain().filter_map(|c| c.downcast_ref::<std::io::Error>()).any(|io| matches!(io.kind(), std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded));
    // libtorch's own writes (the networks' safetensors) give their errno as text.
    io_full || format!("{e:#}").contains("No space left on device")
}

fn run(args: &Args) -> Result<()> {
    cocrit_protocol::shm_fault::install().map_err(anyhow::Error::msg)?;
    let _span = tracing::info_span!("learner").entered();
    let mut configs = Vec::with_capacity(args.run_dir.len());
    for run_dir in &args.run_dir {
        let config = cocrit_learner::config_file::load(&run_dir.join("config.toml")).context(CannotStart)?.config;
        config.validate().with_context(|| format!("{}", run_dir.display())).context(CannotStart)?;
        configs.push((run_dir.clone(), config));
    }
    match configs.as_slice() {
        [(run_dir, config)] => cocrit_learner::shell::run(run_dir, config, args.epoch, args.resume),
        pack => cocrit_learner::shell::pack::run(pack, args.epoch, args.resume),
    }
}
