//! `cocrit-gateway`: carries a run's services between hosts over Eclipse Zenoh.
//!
//! On the learner's host (`serve`, started by the launcher's `--listen`) it admits remote hosts
//! and bridges their actors' samples into the run's shared memory; on another host (`join`,
//! started by `deploy/actors.sh`) it joins a run, starts that host's actors and bridges their
//! samples out and the weights in. TLS with client certificates unless `--insecure`.

mod counts;
mod identity;
mod join;
mod reach;
mod serve;
mod session;
mod wire;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use tracing_subscriber::Layer;

#[derive(Parser, Debug)]
#[command(about = "Bridges a cocrit run's services between hosts over Zenoh")]
struct Args {
    #[command(subcommand)]
    side: SideArgs,
}

#[derive(Subcommand, Debug)]
enum SideArgs {
    /// The learner's host: listen for remote actor hosts.
    Serve {
        /// The run dir (its config.toml is what joining hosts receive).
        #[arg(long)]
        run_dir: PathBuf,
        /// Zenoh endpoint to listen on, e.g. tls/0.0.0.0:7447.
        #[arg(long)]
        listen: String,
        #[command(flatten)]
        security: Security,
    },
    /// Another host: join a run and run actors for it.
    Join {
        /// The learner's host's endpoint, e.g. tls/10.0.0.1:7447.
        #[arg(long)]
        connect: String,
        /// The run's name (the learner's run dir's last path component, printed at its start).
        #[arg(long)]
        run: String,
        /// How many actors to run here.
        #[arg(long)]
        actors: u32,
        /// This host's part of the run (config, logs, counts); must not be another run's.
        #[arg(long)]
        run_dir: PathBuf,
        /// This host's name in the run: its certificate DIR/NAME.pem must name it (deploy/certs.sh
        /// --host NAME); default: the hostname.
        #[arg(long)]
        host: Option<String>,
        #[command(flatten)]
        security: Security,
    },
    /// Diagnostics: sends one payload (hex) to a run's upstream key as host NAME and prints
    /// the learner's host's answer (what its validation says of it).
    #[command(hide = true)]
    SendRaw {
        #[arg(long)]
        connect: String,
        #[arg(long)]
        run: String,
        #[arg(long)]
        host: String,
        #[arg(long)]
        payload_hex: String,
        #[command(flatten)]
        security: Security,
    },
}

#[derive(clap::Args, Debug)]
struct Security {
    /// The folder `deploy/certs.sh` wrote (ca.pem, HOST.pem, HOST.key).
    #[arg(long, required_unless_present = "insecure")]
    certs: Option<PathBuf>,
    /// Plain TCP without authentication or encryption (prints a warning).
    #[arg(long, conflicts_with = "certs")]
    insecure: bool,
}

impl Security {
    fn certificates(&self, host: &str) -> Result<Option<session::Certificates>> {
        if self.insecure {
            tracing::warn!("--insecure: the link is plain TCP, unencrypted, and anyone who reaches the port can join the run");
            return Ok(None);
        }
        let dir = self.certs.as_ref().expect("clap requires --certs without --insecure");
        Ok(Some(session::Certificates::in_dir(dir, host)?))
    }
}

/// The joining side's log filter when `RUST_LOG` is not set.
const JOIN_LOG: &str = "info,zenoh=warn,zenoh::net::runtime::orchestrator=error";

fn hostname() -> Result<String> {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").map_err(|e| anyhow::anyhow!("reading this host's name: {e} (pass --host NAME)"))?;
    Ok(name.trim().to_string())
}

fn main() -> Result<()> {
    let args = Args::parse();
    let handshake_refusals = serve::HandshakeRefusals::default();
    match args.side {
        // Zenoh's TLS listener logs each handshake it refuses: the gateway counts them instead.
        SideArgs::Serve { .. } => cocrit_protocol::logging::init_with("info", |stderr| stderr.with_filter(serve::HandshakeRefusals::quiet()).and_then(handshake_refusals.counter())),
        // A host that is not in says why itself; Zenoh's lines of each try (its id, a timeout,
        // the closed session) only bury that.
        SideArgs::Join { .. } => cocrit_protocol::logging::init_with(JOIN_LOG, |stderr| stderr),
        SideArgs::SendRaw { .. } => cocrit_protocol::logging::init(),
    }
    match args.side {
        SideArgs::Serve { run_dir, listen, security } => serve::run(serve::ServeArgs { certificates: security.certificates("learner")?, run_dir, listen, handshake_refusals }),
        SideArgs::Join { connect, run, actors, run_dir, host, security } => {
            let host = match host {
                Some(h) => h,
                None => hostname()?,
            };
            wire::Keys::new(&host).map_err(|_| anyhow::anyhow!("host name '{host}' must be 1 to 128 letters, digits, '-', '_' or '.' (pass --host NAME)"))?;
            let exe = std::env::current_exe()?;
            let actor_binary = exe.parent().map(|d| d.join("cocrit-actor")).filter(|p| p.exists()).ok_or_else(|| anyhow::anyhow!("cocrit-actor not found next to {}; build the workspace first (deploy/actors.sh does)", exe.display()))?;
            join::run(join::JoinArgs { certificates: security.certificates(&host)?, run_dir, connect, run, host, actors, actor_binary })
        }
        SideArgs::SendRaw { connect, run, host, payload_hex, security } => {
            let payload = (0..payload_hex.len())
                .step_by(2)
                .map(|i| payload_hex.get(i..i + 2).and_then(|b| u8::from_str_radix(b, 16).ok()))
                .collect::<Option<Vec<u8>>>()
                .ok_or_else(|| anyhow::anyhow!("--payload-hex must be pairs of hex digits"))?;
            println!("{}", join::send_raw(&connect, &run, security.certificates(&host)?.as_ref(), payload)?);
            Ok(())
        }
    }
}
