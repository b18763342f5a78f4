//! `cocrit-launch`: resolves a run's configuration, creates its run dir, and starts and
//! supervises its processes (one learner, N actors, one evaluator) until the learner finishes.
//! `deploy/launch.sh` builds the binaries and runs this.

mod cli;
mod ownership;
mod python;
mod supervisor;

use anyhow::Result;
use clap::Parser;

fn main() -> Result<()> {
    cocrit_protocol::logging::init();
    let args = cli::Args::parse();
    let plan = match args.resolve() {
        Ok(plan) => plan,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    };
    let lock = match ownership::RunLock::acquire(&plan.run_dir) {
        Ok(lock) => lock,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let code = runtime.block_on(supervisor::supervise(plan, &lock))?;
    std::process::exit(code);
}
