//! `cocrit-launch`: resolves a run's configuration, creates its run dir, and starts and
//! supervises its processes (one learner, N actors, one evaluator) until the learner finishes.
//! `deploy/launch.sh` builds the binaries and runs this. A run refused before anything starts
//! (bad flags or config, no checkpoint to resume, too little memory or shared memory) exits with
//! status 2 and one line naming the cause, and leaves no new run dir behind.

use clap::Parser;
use cocrit_launch::{cli, ownership, supervisor};
use cocrit_protocol::restart::EXIT_REFUSED;

fn refuse(e: anyhow::Error) -> ! {
    eprintln!("error: {e:#}");
    std::process::exit(EXIT_REFUSED);
}

fn main() {
    cocrit_protocol::logging::init();
    let args = cli::Args::parse();
    let plan = args.resolve().unwrap_or_else(|e| refuse(e));
    let lock = ownership::RunLock::acquire(&plan.run_dir).unwrap_or_else(|e| refuse(e));
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap_or_else(|e| refuse(e.into()));
    let code = runtime.block_on(async {
        let prepared = supervisor::prepare(&plan).await;
        match prepared {
            Ok(prepared) => supervisor::supervise(plan, prepared, &lock).await,
            Err(e) => {
                if !plan.resume {
                    // The run dir this launch made holds nothing but its config yet.
                    let _ = std::fs::remove_dir_all(&plan.run_dir);
                }
                refuse(e)
            }
        }
    });
    std::process::exit(code);
}
