//! `cocrit-launch`: resolves a run's configuration, creates its run dir, and starts and
//! supervises its processes (one learner, N actors, one evaluator) until the learner finishes;
//! or, with `--seeds`/`--sweep`, the same for a pack of runs that one learner trains.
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
    let launch = args.resolve().unwrap_or_else(|e| refuse(e));
    // Every run dir's lock, and a pack's parent's.
    let dirs = launch.pack_dir.iter().chain(launch.runs.iter().map(|p| &p.run_dir));
    let locks: Vec<ownership::RunLock> = dirs.map(|dir| ownership::RunLock::acquire(dir)).collect::<Result<_, _>>().unwrap_or_else(|e| refuse(e));
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap_or_else(|e| refuse(e.into()));
    let code = runtime.block_on(async {
        let prepared = supervisor::prepare(&launch).await;
        match prepared {
            Ok(prepared) => supervisor::supervise(launch, prepared, &locks).await,
            Err(e) => {
                if !launch.resume() {
                    // The run dirs this launch made hold nothing but their configs yet.
                    for dir in launch.made_dirs() {
                        let _ = std::fs::remove_dir_all(dir);
                    }
                }
                refuse(e)
            }
        }
    });
    std::process::exit(code);
}
