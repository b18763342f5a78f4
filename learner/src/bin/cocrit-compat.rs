//! `cocrit-compat`: CKA and NBS compatibility scores computed offline for any two saved
//! networks: the actor against the critic of one run, or one network at two times. A
//! network comes from a run dir (the final `networks/*.safetensors`) or from one of its
//! checkpoints (`RUN_DIR/checkpoints/ckpt-N`). The samples are the replay rows of a run dir
//! (`networks/replay.safetensors`) or of a checkpoint (its replay buffer). Prints one JSON
//! object.
//!
//!   target/release/cocrit-compat --first RUN_DIR:actor --second RUN_DIR:critic
//!   target/release/cocrit-compat --first runs/a/checkpoints/ckpt-000000100000:actor \
//!       --second runs/a:actor --samples-from runs/a

use anyhow::{Context, Result, bail};
use clap::Parser;
use cocrit_learner::checkpoint;
use cocrit_learner::compat::{self, CountSketch};
use cocrit_learner::networks::{ActorNet, CriticNet};
use cocrit_learner::replay::ReplayBuffer;
use cocrit_protocol::RunConfig;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Tensor};

#[derive(Parser, Debug)]
#[command(about = "Compatibility scores (CKA, NBS) between two saved networks")]
struct Args {
    /// First network: RUN_DIR:NET with NET one of actor, critic, actor_target, critic_target,
    /// critic2, critic2_target (those the run's algorithm has).
    #[arg(long)]
    first: String,
    /// Second network, same form.
    #[arg(long)]
    second: String,
    /// Run dir or checkpoint whose replay rows are the samples [default: the first network's]
    #[arg(long)]
    samples_from: Option<PathBuf>,
    /// Samples drawn from those rows; 0 = all.
    #[arg(long, default_value_t = 0)]
    samples: usize,
    /// Count-sketch buckets.
    #[arg(long, default_value_t = 256)]
    buckets: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// The networks a run may save (DDPG's four; TD3 and SAC add the second critic, SAC has no
/// actor target).
const NETWORKS: &str = "actor, critic, actor_target, critic_target, critic2, critic2_target";

/// A saved network of a run.
enum Network {
    Actor(ActorNet),
    Critic(CriticNet),
}

impl Network {
    fn load(spec: &str) -> Result<(Self, RunConfig, PathBuf)> {
        let (dir, name) = spec.rsplit_once(':').with_context(|| format!("'{spec}' is not DIR:NET (DIR a run dir or a checkpoint; NET: {NETWORKS})"))?;
        let dir = PathBuf::from(dir);
        let (run_dir, networks) = locate(&dir);
        let config = cocrit_learner::config_file::load(&run_dir.join("config.toml"))?.config;
        let env = cocrit_learner::env_shape(&config)?;
        let layout = config.actor_layout(env.obs_dim, env.act_dim);
        let path = networks.join(format!("{name}.safetensors"));
        let network = match name {
            "actor" | "actor_target" => {
                let mut a = ActorNet::new(Device::Cpu, layout, config.learner.init);
                a.mlp.load(&path)?;
                Network::Actor(a)
            }
            "critic" | "critic_target" | "critic2" | "critic2_target" => {
                let mut c = CriticNet::new(Device::Cpu, env.obs_dim, env.act_dim, config.learner.hidden, config.learner.init);
                c.mlp.load(&path)?;
                Network::Critic(c)
            }
            other => bail!("unknown network '{other}'; allowed: {NETWORKS}"),
        };
        anyhow::ensure!(path.exists(), "{} has no network {name} (a {} run); the networks an algorithm saves: {NETWORKS}", networks.display(), config.run.algo);
        Ok((network, config, dir))
    }

    fn kernels(&self, obs: &Tensor, action: &Tensor, sketch: &CountSketch) -> [Tensor; 3] {
        match self {
            Network::Actor(a) => compat::actor_kernels(a, obs, sketch),
            Network::Critic(c) => compat::critic_kernels(c, obs, action, sketch),
        }
    }
}

/// (run dir, folder of the network files) of a run dir or of a checkpoint folder.
fn locate(dir: &Path) -> (PathBuf, PathBuf) {
    if dir.join("state.bin").exists() {
        let run_dir = dir.parent().and_then(Path::parent).map_or_else(|| dir.to_path_buf(), Path::to_path_buf);
        (run_dir, dir.to_path_buf())
    } else {
        (dir.to_path_buf(), dir.join("networks"))
    }
}

fn load_replay(dir: &Path) -> Result<ReplayBuffer> {
    if dir.join("state.bin").exists() {
        return match checkpoint::read(dir)?.data_path {
            checkpoint::DataPathState::Replay(state) => Ok(state.replay),
            checkpoint::DataPathState::Segments => bail!("{} is an on-policy run's checkpoint: it holds no replay buffer", dir.display()),
        };
    }
    let config = cocrit_learner::config_file::load(&dir.join("config.toml"))?.config;
    let env = cocrit_learner::env_shape(&config)?;
    let path = dir.join("networks").join("replay.safetensors");
    let tensors = Tensor::read_safetensors(&path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    let rows = tensors.into_iter().find(|(n, _)| n == "rows").map(|(_, t)| t).with_context(|| format!("{} has no 'rows' tensor", path.display()))?;
    ReplayBuffer::from_rows_tensor(&rows, env.obs_dim, env.act_dim)
}

fn main() -> Result<()> {
    let args = Args::parse();
    let (first, config, first_dir) = Network::load(&args.first)?;
    let (second, second_config, _) = Network::load(&args.second)?;
    if config.run.env != second_config.run.env {
        bail!("the two networks come from different environments ({} and {})", config.run.env, second_config.run.env);
    }
    let samples_dir = args.samples_from.clone().unwrap_or(first_dir);
    let replay = load_replay(&samples_dir)?;
    let t0 = Instant::now();
    let rows = compat::sample_rows(&replay, args.samples, args.seed);
    let batch = replay.gather(&rows, tch::Device::Cpu);
    let sketch = CountSketch::new(rows.len(), args.buckets, args.seed);
    let scores = compat::scores(&first.kernels(&batch.obs, &batch.action, &sketch), &second.kernels(&batch.obs, &batch.action, &sketch));
    let out = serde_json::json!({
        "first": args.first,
        "second": args.second,
        "samples": rows.len(),
        "buckets": args.buckets,
        "seconds": t0.elapsed().as_secs_f64(),
        "cka": scores.cka,
        "nbs": scores.nbs,
        "cka_pairs": scores.cka_pairs,
        "nbs_pairs": scores.nbs_pairs,
    });
    println!("{out}");
    Ok(())
}
