//! The launcher's flags, the TOML config they override, and the resolved launch: each run's
//! plan (validated config, actor count, and a fresh run dir with `config.toml` written into
//! it), one run or a pack of them (`--seeds`, `--sweep`; see `crate::pack`).

use anyhow::{Context, Result, bail};
use clap::Parser;
use cocrit_protocol::config::ActorCount;
use cocrit_protocol::messages::TransitionRow;
use cocrit_protocol::shm_budget::{self, RunSizes};
use cocrit_protocol::shm_fault;
use cocrit_learner::algorithms::settings;
use cocrit_learner::checkpoint::{self, WrittenFor, resume};
use cocrit_learner::config_file;
use cocrit_protocol::{Algo, EnvShape, LearnerDevice, RunConfig};
use std::path::{Path, PathBuf};

/// Start a cocrit training run: one learner, N actors and one evaluator on this machine.
#[derive(Parser, Debug, Clone)]
#[command(name = "launch.sh", about, long_about = None)]
pub struct Args {
    /// Environment name (see `deploy/env.sh list`) [default: inverted_pendulum_swingup]
    #[arg(long, conflicts_with = "gym_env")]
    pub env: Option<String>,
    /// A Gymnasium env id (e.g. Pendulum-v1): Python actors and a Python evaluator step it in
    /// place of the rapier ones (Box spaces only)
    #[arg(long, value_name = "ID")]
    pub gym_env: Option<String>,
    /// A Python module to import before making the --gym-env (e.g. pybullet_envs_gymnasium,
    /// which registers PyBullet's envs)
    #[arg(long, value_name = "MODULE", requires = "gym_env")]
    pub gym_module: Option<String>,
    /// Algorithm (each has its own config section: `[ddpg]` for the first four) [default: ddpg-cos]
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(Algo::ALL.map(Algo::name)))]
    pub algo: Option<String>,
    /// Actor processes: a number or `auto` (cores - 1, at least 1) [default: auto]
    #[arg(long)]
    pub actors: Option<String>,
    /// Total env steps of the run [default: 2000000]
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed of the run [default: 0]
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory; must not exist yet (of a pack: its parent, holding a dir per run)
    /// [default: runs/<env>-<algo>-s<seed>-<time>, a pack's runs/<env>-<algo>-pack-<time>]
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Train these seeds as one pack: one learner process updates them together, each run with
    /// its own actors, evaluator and run dir (`s<seed>`) under --run-dir; a list and ranges,
    /// e.g. 0-4 or 0,2,5-7
    #[arg(long, value_name = "SEEDS", conflicts_with = "seed")]
    pub seeds: Option<String>,
    /// Train one run per value of a float field of [learner], [actor] or the algorithm's section
    /// as one pack (with --seeds, every seed of every value), e.g. ddpg.compat_lambda=0.1,0.3,1
    #[arg(long, value_name = "FIELD=V1,V2,...")]
    pub sweep: Option<String>,
    /// Env steps of uniform random actions before the first update [default: 10000]
    #[arg(long)]
    pub warmup: Option<u64>,
    /// Env steps between evaluations [default: 10000]
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Test episodes per evaluation [default: 10]
    #[arg(long)]
    pub eval_episodes: Option<u32>,
    /// Env steps between learner checkpoints (one is also written at the end) [default: 100000]
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Reproducible mode: one actor that waits for the learner after every batch, so a seed
    /// gives identical evals.csv (implies --actors 1; slower) [default: off]
    #[arg(long)]
    pub lockstep: bool,
    /// Learner device: cpu, cuda (an error without a GPU) or auto (CUDA when there is a GPU,
    /// else the CPU) [default: cpu]
    #[arg(long)]
    pub device: Option<String>,
    /// TOML config with [run], [learner], [actor] and the algorithm's own section ([ddpg], [td3], ...; the book's configuration reference); flags override it
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the run in RUN_DIR from its newest valid checkpoint (its config.toml is used;
    /// no other flag may be given)
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["env", "gym_env", "gym_module", "algo", "actors", "steps", "seed", "run_dir", "warmup", "eval_every", "eval_episodes", "checkpoint_every", "lockstep", "device", "config", "resume_from_scratch", "seeds", "sweep"])]
    pub resume: Option<PathBuf>,
    /// Start the run in RUN_DIR over with its config.toml, when it has no checkpoint to resume
    /// from: the run dir as it is is kept, renamed RUN_DIR.before-<time> (no other flag may be given)
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["env", "gym_env", "gym_module", "algo", "actors", "steps", "seed", "run_dir", "warmup", "eval_every", "eval_episodes", "checkpoint_every", "lockstep", "device", "config", "seeds", "sweep"])]
    pub resume_from_scratch: Option<PathBuf>,
    /// Also take actors on other hosts (`deploy/actors.sh --connect ENDPOINT --run NAME`): the
    /// Zenoh endpoint to listen on, e.g. tls/0.0.0.0:7447 [default: this host's actors only]
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// The run's certificates for --listen, as `deploy/certs.sh` made them (ca.pem,
    /// learner.pem, learner.key)
    #[arg(long, value_name = "DIR", requires = "listen")]
    pub certs: Option<PathBuf>,
    /// Listen on plain TCP (tcp/...) without authentication or encryption (prints a warning)
    #[arg(long, requires = "listen", conflicts_with = "certs")]
    pub insecure: bool,
}

/// How remote hosts reach the run (`--listen`).
#[derive(Debug, Clone)]
pub struct Listen {
    pub endpoint: String,
    /// None with `--insecure`.
    pub certs: Option<PathBuf>,
}

/// A validated run, ready to start.
#[derive(Debug, Clone)]
pub struct Plan {
    pub config: RunConfig,
    pub actors: usize,
    pub run_dir: PathBuf,
    /// Continue an existing run from its checkpoint.
    pub resume: bool,
    /// Remote actor hosts may join (the gateway runs).
    pub listen: Option<Listen>,
}

/// What a launch starts: one run, or a pack of runs that one learner process trains.
#[derive(Debug, Clone)]
pub struct Launch {
    /// The runs, in pack order (one for a single run).
    pub runs: Vec<Plan>,
    /// A pack's parent dir (its `pack.json`, the learner's log); None for a single run.
    pub pack_dir: Option<PathBuf>,
}

impl Launch {
    fn single(plan: Plan) -> Self {
        Self { runs: vec![plan], pack_dir: None }
    }

    /// Whether the runs continue from their checkpoints.
    pub fn resume(&self) -> bool {
        self.runs.iter().any(|p| p.resume)
    }

    /// The dirs this launch made (removed again when it is refused before anything starts).
    pub fn made_dirs(&self) -> Vec<PathBuf> {
        match &self.pack_dir {
            Some(parent) => vec![parent.clone()],
            None => self.runs.iter().map(|p| p.run_dir.clone()).collect(),
        }
    }

    /// The dir of the launch's own files: the pack's parent, or the run's dir.
    pub fn home(&self) -> &Path {
        self.pack_dir.as_deref().unwrap_or(&self.runs[0].run_dir)
    }
}

impl Args {
    /// Merges config file and flags, validates, and creates the run dir(s) with their config.
    pub fn resolve(&self) -> Result<Launch> {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(parent) = &self.resume
            && let Some(names) = crate::pack::read_pack_file(parent)?
        {
            return resume_pack(parent, &names, cores);
        }
        if self.seeds.is_some() || self.sweep.is_some() {
            return self.fresh_pack(cores);
        }
        self.resolve_single(cores).map(Launch::single)
    }

    fn resolve_single(&self, cores: usize) -> Result<Plan> {
        let listen = self.listen_plan()?;
        if let Some(run_dir) = &self.resume {
            if crate::ownership::is_held(run_dir) {
                bail!("{}", crate::ownership::in_use(run_dir));
            }
            let resumed = resumed_config(run_dir)?;
            let env = env_spec(&resumed.config)?;
            // The launcher's own look at the checkpoints: a refusal here starts nothing.
            resume::resume_point(run_dir, &WrittenFor::of(&resumed.config, &env))?;
            check_replay_memory(&resumed.config, available_memory())?;
            resumed.rewrite_if_changed(run_dir)?;
            let actors = resumed.config.run.actors.resolve(cores);
            return Ok(Plan { config: resumed.config, actors, run_dir: run_dir.clone(), resume: true, listen });
        }
        if let Some(run_dir) = &self.resume_from_scratch {
            if crate::pack::read_pack_file(run_dir)?.is_some() {
                bail!("{} is a pack's dir: --resume-from-scratch starts one run over (a run dir of the pack, e.g. {}), and --resume {} continues the pack", run_dir.display(), run_dir.join("s0").display(), run_dir.display());
            }
            if crate::ownership::is_held(run_dir) {
                bail!("{}", crate::ownership::in_use(run_dir));
            }
            let resumed = resumed_config(run_dir)?;
            let config = resumed.config;
            check_replay_memory(&config, available_memory())?;
            let actors = config.run.actors.resolve(cores);
            check_shared_memory(&config, actors, shm_fault::space(shm_fault::SHM_DIR).map(|(free, _)| free))?;
            let name = run_dir.file_name().and_then(|n| n.to_str()).with_context(|| format!("{} names no run dir", run_dir.display()))?;
            let kept = run_dir.with_file_name(format!("{name}.before-{}", chrono::Local::now().format("%Y%m%d-%H%M%S")));
            std::fs::rename(run_dir, &kept).with_context(|| format!("renaming {} to {}", run_dir.display(), kept.display()))?;
            create_run_dir(run_dir, &config)?;
            eprintln!("starting {} over from its config; the run dir as it was is kept as {}", run_dir.display(), kept.display());
            return Ok(Plan { config, actors, run_dir: run_dir.clone(), resume: false, listen });
        }
        let mut config = self.fresh_config()?;
        check_replay_memory(&config, available_memory())?;
        let actors = config.run.actors.resolve(cores);
        config.run.actors = ActorCount::Fixed(actors);
        check_shared_memory(&config, actors, shm_fault::space(shm_fault::SHM_DIR).map(|(free, _)| free))?;

        let run_dir = self.run_dir.clone().unwrap_or_else(|| {
            let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S");
            // A Gymnasium id may hold a namespace (`cocrit/Hopper-v0`): one folder all the same.
            PathBuf::from("runs").join(format!("{}-{}-s{}-{stamp}", config.run.env.replace('/', "_"), config.run.algo, config.run.seed))
        });
        if run_dir.exists() {
            if crate::ownership::is_held(&run_dir) {
                bail!("{}", crate::ownership::in_use(&run_dir));
            }
            bail!("run dir {} already exists; pick a new --run-dir (a run never overwrites another)", run_dir.display());
        }
        create_run_dir(&run_dir, &config)?;
        Ok(Plan { config, actors, run_dir, resume: false, listen })
    }

    /// The config of a new run: the config file (or the defaults) with the flags over it,
    /// validated and with the algorithm's section completed; nothing is checked against this
    /// machine and nothing is written.
    pub fn fresh_config(&self) -> Result<RunConfig> {
        let algo = self.algo.as_deref().map(Algo::parse).transpose()?;
        let mut config = match &self.config {
            Some(path) => {
                let loaded = config_file::load_as(path, algo)?;
                for change in &loaded.changes {
                    eprintln!("{}: {change} (this version's format)", path.display());
                }
                loaded.config
            }
            None => RunConfig::default(),
        };
        if let Some(algo) = algo {
            config.run.algo = algo;
        }
        let run = &mut config.run;
        if let Some(env) = &self.env {
            run.env = env.clone();
        }
        if let Some(actors) = &self.actors {
            run.actors = ActorCount::parse(actors)?;
        }
        if self.lockstep {
            run.lockstep = true;
            if self.actors.is_none() {
                run.actors = ActorCount::Fixed(1);
            }
        }
        if let Some(v) = self.steps {
            run.steps = v;
        }
        if let Some(v) = self.seed {
            run.seed = v;
        }
        if let Some(v) = self.warmup {
            run.warmup = v;
        }
        if let Some(v) = self.eval_every {
            run.eval_every = v;
        }
        if let Some(v) = self.eval_episodes {
            run.eval_episodes = v;
        }
        if let Some(v) = self.checkpoint_every {
            config.learner.checkpoint_every = v;
        }
        if let Some(device) = &self.device {
            config.learner.device = LearnerDevice::parse(device)?;
        }
        if let Some(id) = &self.gym_env {
            config.gym = Some(crate::python::gym_section(id, self.gym_module.as_deref())?);
            config.run.env = id.clone();
        } else if self.env.is_some() {
            config.gym = None;
        }
        env_spec(&config)?;
        config.validate()?;
        Ok(settings::resolve(config)?)
    }

    /// A new pack: its runs' configs from the flags, `auto` actors shared out between the runs,
    /// the parent dir with its `pack.json` and a run dir per run.
    fn fresh_pack(&self, cores: usize) -> Result<Launch> {
        if self.listen.is_some() {
            bail!("--listen takes actors on other hosts for one run; a pack (--seeds, --sweep) runs on this host only");
        }
        let seeds = self.seeds.as_deref().map(crate::pack::parse_seeds).transpose()?;
        let sweep = self.sweep.as_deref().map(crate::pack::Sweep::parse).transpose()?;
        let base = self.fresh_config()?;
        let members = crate::pack::members(&base, seeds.as_deref(), sweep.as_ref())?;
        let k = members.len();
        // `auto`: the cores but the learner's, shared out between the runs (at least one each).
        let actors = match base.run.actors {
            ActorCount::Auto => (cores.saturating_sub(1) / k).max(1),
            ActorCount::Fixed(n) => n,
        };
        let batched = base.learner.pack_update == cocrit_protocol::PackUpdate::Batched;
        let threads = pack_threads(&base, batched, self.config.as_deref().is_some_and(sets_learner_threads), cores, k);
        let mut members = members;
        if let Some(threads) = threads {
            for (_, config) in &mut members {
                config.learner.threads = threads;
            }
        }
        for (_, config) in &members {
            check_replay_memory(config, available_memory().map(|bytes| bytes / k as u64)).context(format!("{k} runs' buffers in one learner"))?;
        }
        check_shared_memory(&base, actors * k, shm_fault::space(shm_fault::SHM_DIR).map(|(free, _)| free)).context(format!("{k} runs with {actors} actor(s) each"))?;
        let parent = self.run_dir.clone().unwrap_or_else(|| {
            let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S");
            PathBuf::from("runs").join(format!("{}-{}-pack-{stamp}", base.run.env.replace('/', "_"), base.run.algo))
        });
        if parent.exists() {
            bail!("run dir {} already exists; pick a new --run-dir (a run never overwrites another)", parent.display());
        }
        std::fs::create_dir_all(parent.join("logs")).with_context(|| format!("creating {}", parent.display()))?;
        let made = (|| -> Result<Vec<Plan>> {
            let names: Vec<String> = members.iter().map(|(name, _)| name.clone()).collect();
            crate::pack::write_pack_file(&parent, &names)?;
            members
                .into_iter()
                .map(|(name, mut config)| {
                    config.run.actors = ActorCount::Fixed(actors);
                    let run_dir = parent.join(name);
                    create_run_dir(&run_dir, &config)?;
                    Ok(Plan { config, actors, run_dir, resume: false, listen: None })
                })
                .collect()
        })();
        match made {
            Ok(runs) => Ok(Launch { runs, pack_dir: Some(parent) }),
            Err(e) => {
                let _ = std::fs::remove_dir_all(&parent);
                Err(e)
            }
        }
    }

    fn listen_plan(&self) -> Result<Option<Listen>> {
        let Some(endpoint) = &self.listen else { return Ok(None) };
        if self.certs.is_none() && !self.insecure {
            bail!("--listen {endpoint} needs the run's certificates: --certs DIR (make them with deploy/certs.sh), or --insecure for plain TCP");
        }
        Ok(Some(Listen { endpoint: endpoint.clone(), certs: self.certs.clone() }))
    }
}

/// The shares of a pack's learner (`learner.threads`: each a thread training its share of the K
/// runs), unless the config sets them (None: leave them be). On a CPU as many as there are
/// cores or runs (measured on 2 cores: 0.99-1.12x the runs apart for K = 2..8, one thread 0.50x;
/// deploy/reports/packed_updates.md); on a GPU one, so that every run is in the one batched
/// update. Not for `pack_update = "each"`, whose runs are to match runs alone (one thread).
fn pack_threads(base: &RunConfig, batched: bool, config_sets_them: bool, cores: usize, k: usize) -> Option<usize> {
    if !batched || config_sets_them {
        return None;
    }
    let on_gpu = base.learner.device != LearnerDevice::Cpu && cocrit_learner::device::resolve(base.learner.device).is_ok_and(|d| d.is_cuda());
    Some(if on_gpu { 1 } else { cores.min(k).max(1) })
}

/// Whether the config file at `path` sets `learner.threads` itself.
fn sets_learner_threads(path: &Path) -> bool {
    let table = std::fs::read_to_string(path).ok().and_then(|text| text.parse::<toml::Table>().ok());
    table.is_some_and(|t| t.get("learner").and_then(|l| l.get("threads")).is_some())
}

/// `--resume PARENT` of a pack: every run of it, each continuing from its newest valid
/// checkpoint (a run cut off before its first starts afresh from its config).
fn resume_pack(parent: &Path, names: &[String], cores: usize) -> Result<Launch> {
    if crate::ownership::is_held(parent) {
        bail!("{}", crate::ownership::in_use(parent));
    }
    let mut runs = Vec::with_capacity(names.len());
    for name in names {
        let run_dir = parent.join(name);
        if crate::ownership::is_held(&run_dir) {
            bail!("{}", crate::ownership::in_use(&run_dir));
        }
        if crate::pack::completed(&run_dir) {
            eprintln!("{}: finished (its summary says completed); the pack's other runs go on", run_dir.display());
            continue;
        }
        let resumed = resumed_config(&run_dir).with_context(|| format!("the pack's run {name}"))?;
        if !checkpoint::list(&run_dir)?.is_empty() {
            let env = env_spec(&resumed.config)?;
            resume::resume_point(&run_dir, &WrittenFor::of(&resumed.config, &env)).with_context(|| format!("the pack's run {name}"))?;
        }
        check_replay_memory(&resumed.config, available_memory().map(|bytes| bytes / names.len() as u64))?;
        resumed.rewrite_if_changed(&run_dir)?;
        let actors = resumed.config.run.actors.resolve(cores);
        runs.push(Plan { config: resumed.config, actors, run_dir, resume: true, listen: None });
    }
    if runs.is_empty() {
        bail!("every run of the pack in {} has finished: nothing to resume", parent.display());
    }
    let configs: Vec<(PathBuf, RunConfig)> = runs.iter().map(|p| (p.run_dir.clone(), p.config.clone())).collect();
    cocrit_learner::shell::pack::check(&configs)?;
    Ok(Launch { runs, pack_dir: Some(parent.to_path_buf()) })
}

/// A new run dir with its `logs/` and `config.toml`; on a failure, nothing is left of it.
fn create_run_dir(run_dir: &Path, config: &RunConfig) -> Result<()> {
    let path = run_dir.join("config.toml");
    let created = std::fs::create_dir_all(run_dir.join("logs"))
        .with_context(|| format!("creating run dir {}", run_dir.display()))
        .and_then(|()| std::fs::write(&path, config.to_toml()).with_context(|| format!("writing {}", path.display())));
    if created.is_err() {
        let _ = std::fs::remove_dir_all(run_dir);
    }
    created
}

/// The config of a run dir to resume, checked and with `[acting]` computed again from the
/// algorithm's section, and what its file needs to be in this version's format.
struct Resumed {
    config: RunConfig,
    /// The file's config as it was read (before `[acting]` was computed again).
    read: RunConfig,
    changes: Vec<String>,
}

fn resumed_config(run_dir: &Path) -> Result<Resumed> {
    let path = run_dir.join("config.toml");
    if !path.exists() {
        bail!("{} is not a run dir to resume: it has no config.toml", run_dir.display());
    }
    let loaded = config_file::load_run_dir(&path)?;
    let mut config = loaded.config.clone();
    config.acting = None;
    let config = settings::resolve(config).with_context(|| format!("resuming {}", run_dir.display()))?;
    env_spec(&config)?;
    Ok(Resumed { config, read: loaded.config, changes: loaded.changes })
}

impl Resumed {
    /// A config.toml of an older format (or whose `[acting]` no longer follows its section) is
    /// rewritten in this version's, the original kept beside it as `config.toml.orig`, and each
    /// change is printed.
    fn rewrite_if_changed(&self, run_dir: &Path) -> Result<()> {
        if self.config == self.read {
            return Ok(());
        }
        let path = run_dir.join("config.toml");
        let original = run_dir.join("config.toml.orig");
        if !original.exists() {
            std::fs::copy(&path, &original).with_context(|| format!("keeping {} as {}", path.display(), original.display()))?;
        }
        std::fs::write(&path, self.config.to_toml()).with_context(|| format!("writing {}", path.display()))?;
        for change in &self.changes {
            eprintln!("{}: {change}", path.display());
        }
        eprintln!("{}: rewritten in this version's format (the original kept as {})", path.display(), original.display());
        Ok(())
    }
}

/// The run's env (a registered one or the `[gym]` section's), or an error naming the field.
fn env_spec(config: &RunConfig) -> Result<EnvShape> {
    Ok(config.env_shape(|name| cocrit_envs::spec(name).map(|s| EnvShape { name: s.name.into(), obs_dim: s.obs_dim, act_dim: s.act_dim, max_episode_steps: s.max_episode_steps }))?)
}

/// The replay buffer's rows must fit in the memory the machine has available (`available`
/// bytes; unknown: not checked), or the learner dies on its first allocation. The on-policy
/// algorithms keep no replay buffer.
fn check_replay_memory(config: &RunConfig, available: Option<u64>) -> Result<()> {
    if config.run.algo.on_policy() {
        return Ok(());
    }
    let spec = env_spec(config)?;
    let row_bytes = replay_row_bytes(&spec);
    let capacity = config.learner.replay_capacity as u64;
    let needed = replay_bytes(config)?;
    match available {
        Some(available) if needed > available => bail!(
            "config field `learner.replay_capacity` = {capacity}: the replay buffer needs {:.1} GiB ({row_bytes} bytes a row on {}), more than the {:.1} GiB this machine has available; allowed here: at most {} rows",
            needed as f64 / GIB,
            spec.name,
            available as f64 / GIB,
            available / row_bytes
        ),
        _ => Ok(()),
    }
}

fn replay_row_bytes(spec: &EnvShape) -> u64 {
    (TransitionRow::width(spec.obs_dim, spec.act_dim) * std::mem::size_of::<f32>()) as u64
}

/// The bytes of the run's full replay buffer (0 for the on-policy algorithms, which keep none).
pub fn replay_bytes(config: &RunConfig) -> Result<u64> {
    if config.run.algo.on_policy() {
        return Ok(0);
    }
    Ok((config.learner.replay_capacity as u64).saturating_mul(replay_row_bytes(&env_spec(config)?)))
}

const GIB: f64 = (1u64 << 30) as f64;
const MIB: f64 = (1u64 << 20) as f64;

/// The run's shared memory (`shm_budget`) must fit in what /dev/shm has free (`free` bytes;
/// unknown: not checked), or its first samples would die of SIGBUS.
pub fn check_shared_memory(config: &RunConfig, actors: usize, free: Option<u64>) -> Result<()> {
    let spec = env_spec(config)?;
    let layout = config.actor_layout(spec.obs_dim, spec.act_dim);
    let sizes = RunSizes {
        actors,
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        batch_rows: if config.run.algo.on_policy() { 0 } else { config.actor.batch_rows },
        segment_steps: config.acting()?.segment_steps,
        param_count: layout.param_count(),
        eval_episodes: config.run.eval_episodes as usize,
        max_episode_steps: spec.max_episode_steps,
    };
    let needed = shm_budget::run_bytes(&sizes);
    match free {
        Some(free) if needed > free => bail!(
            "the run needs {:.1} MiB of shared memory but {} has {:.1} MiB free (it grows with `run.eval_episodes` = {}, `learner.hidden` = {} and `run.actors` = {actors}); free space there (stale iox2_* files of other programs), enlarge it (mount -o remount,size=1G {shm_dir}, or docker --shm-size) or lower those fields",
            needed as f64 / MIB,
            shm_fault::SHM_DIR,
            free as f64 / MIB,
            config.run.eval_episodes,
            config.learner.hidden,
            shm_dir = shm_fault::SHM_DIR,
        ),
        _ => Ok(()),
    }
}

/// MemAvailable of /proc/meminfo in bytes (None where there is no such file).
fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kib: u64 = text.lines().find_map(|l| l.strip_prefix("MemAvailable:"))?.trim().strip_suffix("kB")?.trim().parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn args(extra: &[&str]) -> Args {
        Args::try_parse_from(std::iter::once("launch.sh").chain(extra.iter().copied())).unwrap()
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cocrit-cli-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_packs_learner_gets_a_share_of_its_runs_per_core_on_a_cpu_unless_the_config_says() {
        let base = RunConfig::default();
        assert_eq!(pack_threads(&base, true, false, 2, 4), Some(2));
        assert_eq!(pack_threads(&base, true, false, 16, 3), Some(3), "no more shares than runs");
        assert_eq!(pack_threads(&base, true, true, 2, 4), None, "the config's own");
        assert_eq!(pack_threads(&base, false, false, 2, 4), None, "each run updated as alone");
        // `auto` on a machine without a GPU is the CPU's.
        let mut auto = base.clone();
        auto.learner.device = LearnerDevice::Auto;
        if cocrit_learner::device::resolve(LearnerDevice::Auto).is_ok_and(|d| !d.is_cuda()) {
            assert_eq!(pack_threads(&auto, true, false, 2, 4), Some(2));
        }
    }

    #[test]
    fn a_replay_buffer_larger_than_the_available_memory_is_refused_with_the_field_named() {
        let dir = temp_dir("replay-memory");
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("c.toml");
        std::fs::write(&cfg, "[learner]\nreplay_capacity = 100000000000\n").unwrap();
        let e = args(&["--config", cfg.to_str().unwrap(), "--run-dir", dir.join("run").to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("learner.replay_capacity") && e.contains("100000000000") && e.contains("GiB") && e.contains("at most"), "{e}");
        assert!(!dir.join("run").exists(), "nothing is created for a refused run");
        // The figures: the swing-up's rows are 2 * 5 + 1 + 4 = 15 floats, 60 bytes.
        let mut config = RunConfig::default();
        config.learner.replay_capacity = 1000;
        check_replay_memory(&config, Some(60_000)).unwrap();
        let e = check_replay_memory(&config, Some(59_999)).unwrap_err().to_string();
        assert!(e.contains("60 bytes a row on inverted_pendulum_swingup") && e.contains("at most 999 rows"), "{e}");
        check_replay_memory(&config, None).unwrap();
        config.run.algo = cocrit_protocol::Algo::Ppo;
        check_replay_memory(&config, Some(1)).expect("PPO keeps no replay buffer");
        assert!(available_memory().is_some_and(|b| b > 1 << 20), "this machine reports MemAvailable");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_whose_shared_memory_exceeds_dev_shms_free_space_is_refused_with_the_fields_named() {
        let mut config = RunConfig::default();
        config.run.env = "half_cheetah".into();
        let mut config = settings::resolve(config).unwrap();
        // Measured: 40.8 MiB for one actor and 10 test episodes.
        check_shared_memory(&config, 1, Some(42 << 20)).unwrap();
        let e = check_shared_memory(&config, 1, Some(40 << 20)).unwrap_err().to_string();
        assert!(e.contains("needs 41.") && e.contains("/dev/shm has 40.0 MiB free") && e.contains("run.eval_episodes` = 10"), "{e}");
        config.run.eval_episodes = 100;
        assert!(check_shared_memory(&config, 1, Some(64 << 20)).is_err(), "100 test episodes need ~170 MiB");
        check_shared_memory(&config, 1, None).unwrap();
    }

    #[test]
    fn help_shows_the_real_defaults() {
        let help = Args::command().render_help().to_string();
        let d = RunConfig::default().run;
        for expected in [
            format!("[default: {}]", d.env),
            format!("[default: {}]", d.algo),
            format!("[default: {}]", d.steps),
            format!("[default: {}]", d.seed),
            format!("[default: {}]", d.warmup),
            format!("[default: {}]", d.eval_every),
            format!("[default: {}]", d.eval_episodes),
            "[default: auto]".to_string(),
            format!("[default: {}]", RunConfig::default().learner.checkpoint_every),
        ] {
            assert!(help.contains(&expected), "help lacks {expected}:\n{help}");
        }
        assert!(help.contains(&format!("[possible values: {}]", Algo::ALL.map(Algo::name).join(", "))), "help lists exactly the algorithms there are:\n{help}");
    }

    #[test]
    fn the_algorithms_section_is_completed_checked_and_recorded_with_what_the_actors_need() {
        let dir = temp_dir("sections");
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("c.toml");
        std::fs::write(&cfg, "[run]\nsteps = 5000\nwarmup = 1000\n[d4pg]\nn_step = 3\n").unwrap();
        let plan = args(&["--config", cfg.to_str().unwrap(), "--algo", "d4pg", "--run-dir", dir.join("d4pg").to_str().unwrap()]).resolve().unwrap().runs.remove(0);
        let written = std::fs::read_to_string(dir.join("d4pg/config.toml")).unwrap();
        assert!(written.contains("[d4pg]") && written.contains("atoms = 51") && written.contains("[acting]"), "{written}");
        assert_eq!(plan.config.acting().unwrap().n_step, 3, "the actors' N comes from [d4pg]");
        let e = args(&["--config", cfg.to_str().unwrap(), "--algo", "td3", "--run-dir", dir.join("td3").to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("[d4pg] is another algorithm's section") && e.contains("[td3]"), "{e}");
        std::fs::write(&cfg, "[run]\nsteps = 5000\nwarmup = 1000\n[ddpg]\ncompat_lambda = 3.0\n").unwrap();
        let e = args(&["--config", cfg.to_str().unwrap(), "--run-dir", dir.join("bad").to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("ddpg.compat_lambda") && e.contains("[0, 1]"), "{e}");
        assert!(!dir.join("td3").exists() && !dir.join("bad").exists(), "a refused run leaves no run dir behind");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_former_run_dirs_config_is_resumed_in_this_versions_format_and_the_original_kept() {
        let dir = temp_dir("former");
        std::fs::create_dir_all(&dir).unwrap();
        let former = "[run]\nenv = \"inverted_pendulum_swingup\"\nalgo = \"ddpg-c\"\nseed = 0\nsteps = 5000\nwarmup = 1000\nactors = 1\n[learner]\ncompat_lambda = 0.3\n[actor]\n[td3]\n[sac]\n[d4pg]\n[ppo]\n[a2c]\n";
        std::fs::write(dir.join("config.toml"), former).unwrap();
        let resumed = resumed_config(&dir).unwrap();
        assert_eq!(resumed.config.algorithm["compat_lambda"].as_float(), Some(0.3), "the setting that applied is kept");
        assert_eq!(std::fs::read_to_string(dir.join("config.toml")).unwrap(), former, "nothing is rewritten before the resume is accepted");
        resumed.rewrite_if_changed(&dir).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("config.toml.orig")).unwrap(), former, "the original is kept");
        assert_eq!(RunConfig::from_file(&dir.join("config.toml")).unwrap(), resumed.config, "the rewritten config is today's, with [acting]");
        let again = resumed_config(&dir).unwrap();
        assert_eq!(again.config, resumed.config);
        assert_eq!(again.config, again.read, "a second resume changes nothing");
        // Without a checkpoint the launcher refuses the resume, naming the way out.
        let e = args(&["--resume", dir.to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("there is no checkpoint in") && e.contains("--resume-from-scratch"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn flags_override_the_config_file_and_the_resolved_config_is_written() {
        let dir = temp_dir("override");
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("c.toml");
        std::fs::write(&cfg, "[run]\nsteps = 5000\nwarmup = 1000\nseed = 3\n[learner]\nbatch_size = 64\n").unwrap();
        let run_dir = dir.join("run");
        let plan = args(&["--config", cfg.to_str().unwrap(), "--seed", "9", "--actors", "2", "--run-dir", run_dir.to_str().unwrap()])
            .resolve()
            .unwrap()
            .runs
            .remove(0);
        assert_eq!(plan.config.run.steps, 5000);
        assert_eq!(plan.config.run.seed, 9);
        assert_eq!(plan.config.learner.batch_size, 64);
        assert_eq!(plan.actors, 2);
        let written = RunConfig::from_file(&run_dir.join("config.toml")).unwrap();
        assert_eq!(written, plan.config);
        let on_cuda = args(&["--device", "cuda", "--run-dir", dir.join("cuda").to_str().unwrap()]).resolve().unwrap().runs.remove(0);
        assert_eq!(on_cuda.config.learner.device, LearnerDevice::Cuda, "the launcher only records it; the learner checks for a GPU");
        let lockstep = args(&["--lockstep", "--run-dir", dir.join("lockstep").to_str().unwrap()]).resolve().unwrap().runs.remove(0);
        assert!(lockstep.config.run.lockstep);
        assert_eq!(lockstep.actors, 1, "--lockstep implies one actor");
        let again = args(&["--run-dir", run_dir.to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(again.contains("already exists"), "{again}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_input_names_the_field_and_the_allowed_values() {
        let dir = temp_dir("bad");
        let e = args(&["--env", "moon_lander", "--run-dir", dir.to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("moon_lander") && e.contains("inverted_pendulum_swingup"), "{e}");
        let e = Args::try_parse_from(["launch.sh", "--algo", "trpo"]).unwrap_err().to_string();
        assert!(e.contains("'trpo'") && e.contains(&Algo::ALL.map(Algo::name).join(", ")), "the refusal lists every algorithm: {e}");
        let e = args(&["--actors", "0", "--run-dir", dir.to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("run.actors"), "{e}");
        let e = args(&["--lockstep", "--actors", "2", "--run-dir", dir.to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("run.lockstep") && e.contains("actors = 1"), "{e}");
        let e = args(&["--device", "tpu", "--run-dir", dir.to_str().unwrap()]).resolve().unwrap_err().to_string();
        assert!(e.contains("learner.device") && e.contains("'tpu'") && e.contains("auto, cpu, cuda"), "{e}");
        assert!(!dir.exists(), "a refused run leaves no run dir behind");
    }
}
