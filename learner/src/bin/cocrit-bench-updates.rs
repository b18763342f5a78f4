//! `cocrit-bench-updates`: the learner's update rate alone (no IPC, no actors), per
//! algorithm, the cost of one compatibility score and of one checkpoint over a full buffer, on
//! a replay buffer of random transitions of the given env's sizes. Compare with a run's
//! `updates_per_s` in train.csv to get the cost of ingesting and broadcasting.
//!
//!   target/release/cocrit-bench-updates [--env NAME] [--algo NAME ...] [--updates N]
//!       [--rounds R] [--threads T] [--device cpu|cuda|auto] [--json]
//!
//! With `--json` it prints only the update rates, one JSON line per algorithm
//! (`deploy/bench/updates.sh` sets them beside PyTorch's). With `--runs K` it times K runs of
//! each algorithm (the DDPG family, td3, sac) updated as one pack (`algorithms::ddpg::pack`,
//! `algorithms::td3::pack`, `algorithms::sac::pack`) against the same K runs updated one after another, in alternating
//! rounds, and prints one JSON line per algorithm: run-updates/s both ways and their ratio.

use anyhow::Result;
use clap::Parser;
use cocrit_learner::checkpoint;
use cocrit_learner::compat;
use cocrit_learner::algorithms::{self, Algorithm};
use cocrit_learner::q_max::QMax;
use cocrit_learner::replay::ReplayBuffer;
use cocrit_protocol::messages::TransitionRow;
use cocrit_learner::replay::Batch;
use cocrit_learner::algorithms::ddpg::{pack::DdpgPack, Ddpg};
use cocrit_learner::algorithms::sac::{pack::SacPack, Sac};
use cocrit_learner::algorithms::td3::{pack::Td3Pack, Td3};
use cocrit_learner::figures::UpdateFigures;
use cocrit_protocol::{Algo, LearnerDevice, RunConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;
use tch::Device;

/// Updates before each algorithm's timed rounds (PyTorch's benchmark warms up with 50 too).
const WARMUP_UPDATES: usize = 50;

/// An off-policy algorithm by name (the on-policy ones update per rollout, not per batch).
fn off_policy_algo(name: &str) -> Result<Algo, String> {
    match Algo::parse(name) {
        Ok(algo) if !algo.on_policy() => Ok(algo),
        _ => Err(format!("'{name}' is not an off-policy algorithm; allowed: {}", Algo::OFF_POLICY_NAMES)),
    }
}

#[derive(Parser, Debug)]
#[command(about = "Learner updates/s without IPC, per algorithm")]
struct Args {
    #[arg(long, default_value = "inverted_pendulum_swingup")]
    env: String,
    /// Off-policy algorithms to time (repeat the flag for several) [default: every one]
    #[arg(long = "algo", value_parser = off_policy_algo)]
    algos: Vec<Algo>,
    /// Updates per timed round.
    #[arg(long, default_value_t = 1000)]
    updates: usize,
    /// Timed rounds per algorithm (the median is reported).
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// libtorch intra-op threads [default: learner.threads]
    #[arg(long)]
    threads: Option<usize>,
    /// Where the networks live: cpu, cuda or auto
    #[arg(long, default_value = "cpu", value_parser = |s: &str| LearnerDevice::parse(s))]
    device: LearnerDevice,
    /// Print one JSON line of updates/s per algorithm and nothing else
    #[arg(long)]
    json: bool,
    /// Time K runs updated as one pack against K updated apart (the DDPG family, td3, sac)
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=256))]
    runs: Option<u64>,
}

/// One algorithm's K runs, updated two ways: as one pack, and one after another.
trait PackBench {
    fn packed(&mut self, batches: &[Vec<Batch>]) -> Vec<UpdateFigures>;
    fn apart(&mut self, batches: &[Vec<Batch>]) -> Vec<UpdateFigures>;
}

/// K runs of a DDPG-family algorithm: a pack of K, and K more updated apart.
struct DdpgPackBench {
    packed: Vec<Ddpg>,
    pack: DdpgPack,
    apart: Vec<Ddpg>,
    q_max: Vec<QMax>,
}

impl PackBench for DdpgPackBench {
    fn packed(&mut self, batches: &[Vec<Batch>]) -> Vec<UpdateFigures> {
        let lists: Vec<&[Batch]> = batches.iter().map(Vec::as_slice).collect();
        self.pack.update(&mut self.packed.iter_mut().collect::<Vec<_>>(), &lists, &self.q_max)
    }

    fn apart(&mut self, batches: &[Vec<Batch>]) -> Vec<UpdateFigures> {
        self.apart.iter_mut().zip(batches).zip(&self.q_max).map(|((run, b), q)| run.update(b, q)).collect()
    }
}

/// The batched update of a pack whose runs draw from their own generators (td3, sac).
type DrawingUpdate<A, P> = fn(&mut P, &mut [&mut A], &[&[Batch]], &mut [&mut dyn rand::RngCore]) -> Vec<UpdateFigures>;

/// K runs of td3 or sac: a pack of K with a generator each, and K more updated apart.
struct DrawingPackBench<A, P> {
    packed: Vec<A>,
    pack: P,
    update: DrawingUpdate<A, P>,
    apart: Vec<A>,
    rngs: Vec<ChaCha8Rng>,
}

impl<A: Algorithm, P> DrawingPackBench<A, P> {
    /// `runs` runs made by `build` (from their seed) packed by `pack`, and `runs` more apart.
    fn new(runs: usize, build: impl Fn(usize) -> A, pack: impl FnOnce(&mut [&mut A]) -> Result<P>, update: DrawingUpdate<A, P>) -> Result<Self> {
        let (mut packed, apart): (Vec<A>, Vec<A>) = ((0..runs).map(&build).collect(), (0..runs).map(&build).collect());
        let pack = pack(&mut packed.iter_mut().collect::<Vec<_>>())?;
        Ok(Self { packed, pack, update, apart, rngs: (0..runs as u64).map(ChaCha8Rng::seed_from_u64).collect() })
    }
}

impl<A: Algorithm, P> PackBench for DrawingPackBench<A, P> {
    fn packed(&mut self, batches: &[Vec<Batch>]) -> Vec<UpdateFigures> {
        let lists: Vec<&[Batch]> = batches.iter().map(Vec::as_slice).collect();
        let mut rngs: Vec<&mut dyn rand::RngCore> = self.rngs.iter_mut().map(|r| r as &mut dyn rand::RngCore).collect();
        (self.update)(&mut self.pack, &mut self.packed.iter_mut().collect::<Vec<_>>(), &lists, &mut rngs)
    }

    fn apart(&mut self, batches: &[Vec<Batch>]) -> Vec<UpdateFigures> {
        self.apart.iter_mut().zip(batches).zip(&mut self.rngs).map(|((run, b), rng)| run.update(b, &QMax::default(), rng)).collect()
    }
}

/// The pack bench of `algo` for `runs` runs of `layout` with the default settings.
fn pack_bench(algo: Algo, runs: usize, run_config: &RunConfig, layout: cocrit_protocol::ActorLayout, replay: &ReplayBuffer, q_max: QMax, device: Device) -> Result<Box<dyn PackBench>> {
    let seeded = |seed: usize| tch::manual_seed(seed as i64);
    if Algo::DDPG_FAMILY.contains(&algo) {
        let settings = algorithms::ddpg::config::DdpgConfig::default();
        let build = |seed: usize| {
            seeded(seed);
            let mut run = Ddpg::new(device, layout, &run_config.learner, &settings, algo)?;
            run.recompute_baseline(replay);
            Ok(run)
        };
        let (mut packed, apart) = ((0..runs).map(build).collect::<Result<Vec<_>>>()?, (0..runs).map(build).collect::<Result<Vec<_>>>()?);
        let pack = DdpgPack::new(&mut packed.iter_mut().collect::<Vec<_>>())?;
        return Ok(Box::new(DdpgPackBench { packed, pack, apart, q_max: vec![q_max; runs] }));
    }
    match algo {
        Algo::Td3 => {
            let settings = algorithms::td3::config::Td3Config::default();
            let build = |seed: usize| {
                seeded(seed);
                Td3::new(device, layout, &run_config.learner, &settings)
            };
            Ok(Box::new(DrawingPackBench::new(runs, build, |r| Td3Pack::new(r), Td3Pack::update)?))
        }
        Algo::Sac => {
            let settings = algorithms::sac::config::SacConfig::default();
            let layout = layout.with_head(cocrit_protocol::PolicyHead::SquashedGaussian);
            let build = |seed: usize| {
                seeded(seed);
                Sac::new(device, layout, &run_config.learner, &settings)
            };
            Ok(Box::new(DrawingPackBench::new(runs, build, |r| SacPack::new(r), SacPack::update)?))
        }
        _ => anyhow::bail!("--runs packs the DDPG family, td3 and sac; {algo} is none of them"),
    }
}

/// K runs of each algorithm in `args.algos` (default the DDPG family's four; td3 too) as one
/// pack against the same K runs updated one after another: run-updates/s both ways, in
/// alternating rounds (the median of each side, and the median of the rounds' ratios), one JSON
/// line each.
fn bench_packs(args: &Args, runs: usize, run_config: &RunConfig, replay: &ReplayBuffer, q_max: QMax, device: Device, threads: usize) -> Result<()> {
    let algos = if args.algos.is_empty() { Algo::DDPG_FAMILY.to_vec() } else { args.algos.clone() };
    let spec = cocrit_envs::spec(&args.env)?;
    let layout = run_config.actor_layout(spec.obs_dim, spec.act_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let batch_size = run_config.learner.batch_size;
    let mut batches: Vec<Vec<Batch>> = (0..runs).map(|_| vec![Batch::new(batch_size, spec.obs_dim, spec.act_dim, device)]).collect();
    let mut figures = cocrit_learner::figures::FigureLog::new(device);
    for algo in algos {
        let mut bench = pack_bench(algo, runs, run_config, layout, replay, q_max, device)?;
        let mut time = |packed: bool, updates: usize| {
            let t0 = Instant::now();
            for k in 0..updates {
                for run_batches in batches.iter_mut() {
                    replay.sample_into(&mut run_batches[0], &mut rng);
                }
                let out = if packed { bench.packed(&batches) } else { bench.apart(&batches) };
                for f in &out {
                    figures.record(f);
                }
                if k % 200 == 199 || k + 1 == updates {
                    figures.read();
                }
            }
            (runs * updates) as f64 / t0.elapsed().as_secs_f64()
        };
        time(true, WARMUP_UPDATES);
        time(false, WARMUP_UPDATES);
        // Rounds of about as many run-updates as one run's --updates.
        let updates = (args.updates / runs).max(20);
        let (mut together, mut separate, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..args.rounds {
            let (a, b) = (time(true, updates), time(false, updates));
            together.push(a);
            separate.push(b);
            ratios.push(a / b);
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            (v[v.len() / 2] * 1000.0).round() / 1000.0
        };
        println!(
            "{}",
            serde_json::json!({"algo": algo.name(), "env": spec.name, "obs": spec.obs_dim, "act": spec.act_dim, "runs": runs, "threads": threads, "device": format!("{device:?}"), "packed_run_updates_per_s": median(together), "separate_run_updates_per_s": median(separate), "ratio": median(ratios)})
        );
    }
    Ok(())
}

/// A learner state around `replay` as the replay path would checkpoint it.
fn checkpoint_state(replay: ReplayBuffer, rng: ChaCha8Rng, written_for: checkpoint::WrittenFor) -> checkpoint::LearnerState {
    checkpoint::LearnerState {
        written_for,
        run: checkpoint::LoopState {
            counters: checkpoint::Counters { env_steps: replay.len() as u64, ..Default::default() },
            epoch: 1,
            wall_s: 0.0,
            next_log_at: 0,
            next_checkpoint_at: 0,
            rng,
            evaluations: cocrit_learner::evaluation::Evaluations::new(10_000),
            overestimation: Default::default(),
        },
        data_path: checkpoint::DataPathState::Replay(Box::new(checkpoint::ReplayState { replay, q_max: QMax::default(), next_refresh_at: 0, last_compat: None })),
        algorithm: checkpoint::AlgorithmState::named(Algo::Ddpg.name()),
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    let spec = cocrit_envs::spec(&args.env)?;
    let mut run_config = RunConfig::default();
    let config = run_config.learner.clone();
    let threads = args.threads.unwrap_or(config.threads);
    // As the learner does (see `denormals`); `COCRIT_BENCH_KEEP_DENORMALS=1` leaves them, to
    // measure what flushing them is worth.
    if std::env::var_os("COCRIT_BENCH_KEEP_DENORMALS").is_none() {
        cocrit_learner::denormals::flush_to_zero();
    }
    tch::set_num_threads(threads as i32);
    let device = cocrit_learner::device::resolve(args.device)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut replay = ReplayBuffer::new(config.replay_capacity, spec.obs_dim, spec.act_dim);
    let mut row = Vec::new();
    for _ in 0..config.replay_capacity {
        row.clear();
        let obs: Vec<f32> = (0..spec.obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let act: Vec<f32> = (0..spec.act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        TransitionRow { obs: &obs, action: &act, reward: rng.random_range(-1.0..1.0), next_obs: &obs, terminated: false, from_warmup: false, steps: 1 }.append_to(&mut row);
        replay.push_row(&row);
    }
    let mut q_max = QMax::default();
    q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 10.0, ..Default::default() });
    if let Some(runs) = args.runs {
        return bench_packs(&args, runs as usize, &run_config, &replay, q_max, device, threads);
    }
    let mut figures = cocrit_learner::figures::FigureLog::new(device);
    let mut batch = [Batch::new(config.batch_size, spec.obs_dim, spec.act_dim, device)];
    if !args.json {
        println!("env {} (obs {}, act {}), batch {}, hidden {}, {threads} thread(s), {device:?}, {} updates x {} rounds", spec.name, spec.obs_dim, spec.act_dim, config.batch_size, config.hidden, args.updates, args.rounds);
        println!("| algo | updates/s (median) | vs ddpg | baseline pass over 5e4 (ms) | weights to host (us) |");
        println!("|---|---|---|---|---|");
    }
    let mut ddpg_rate = None;
    let algos = if args.algos.is_empty() { Algo::OFF_POLICY.to_vec() } else { args.algos.clone() };
    for algo in algos {
        tch::manual_seed(0);
        run_config.run.algo = algo;
        let mut learner = algorithms::build(device, run_config.actor_layout(spec.obs_dim, spec.act_dim), &run_config)?;
        let t0 = Instant::now();
        let baseline = learner.refresh(&replay).map(|_| format!("{:.1}", t0.elapsed().as_secs_f64() * 1e3));
        // Untimed, as PyTorch's benchmark does: the allocator's and caches' first updates.
        let mut updates = |learner: &mut dyn Algorithm, n: usize| {
            for k in 0..n {
                replay.sample_into(&mut batch[0], &mut rng);
                figures.record(&learner.update(&batch, &q_max, &mut rng));
                // As in a run: the figures are read once per log period (1000 updates).
                if k % 1000 == 999 || k + 1 == n {
                    figures.read();
                }
            }
        };
        updates(learner.as_mut(), WARMUP_UPDATES);
        let mut rates = Vec::new();
        for _ in 0..args.rounds {
            let t0 = Instant::now();
            updates(learner.as_mut(), args.updates);
            rates.push(args.updates as f64 / t0.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        let median = rates[rates.len() / 2];
        if args.json {
            println!("{}", serde_json::json!({"side": "cocrit", "algo": algo.name(), "env": spec.name, "threads": threads, "updates_per_s": (median * 10.0).round() / 10.0, "obs": spec.obs_dim, "act": spec.act_dim}));
            continue;
        }
        let base = *ddpg_rate.get_or_insert(median);
        let t0 = Instant::now();
        for _ in 0..100 {
            std::hint::black_box(learner.policy_mut().broadcast_values());
        }
        let to_host_us = t0.elapsed().as_secs_f64() * 1e6 / 100.0;
        println!("| {algo} | {median:.0} | {:.3} | {} | {to_host_us:.1} |", median / base, baseline.as_deref().unwrap_or("-"));
    }
    if args.json {
        return Ok(());
    }
    tch::manual_seed(0);
    run_config.run.algo = Algo::Ddpg;
    let learner = algorithms::build(Device::Cpu, run_config.actor_layout(spec.obs_dim, spec.act_dim), &run_config)?;
    let rows: Vec<usize> = (0..replay.len()).collect();
    let mut seconds = Vec::new();
    for round in 0..3 {
        let t0 = Instant::now();
        compat::actor_critic_scores(learner.policy(), learner.critic(), &replay, &rows, config.compat_buckets, round);
        seconds.push(t0.elapsed().as_secs_f64());
    }
    seconds.sort_by(f64::total_cmp);
    println!("compatibility score (actor vs critic, {} samples, {} buckets, CKA and NBS over 9 layer pairs): {:.2} s (median of 3)", rows.len(), config.compat_buckets, seconds[1]);

    let run_dir = std::env::temp_dir().join(format!("cocrit-bench-checkpoint-{}", std::process::id()));
    std::fs::create_dir_all(&run_dir)?;
    let env = cocrit_protocol::EnvShape { name: spec.name.into(), obs_dim: spec.obs_dim, act_dim: spec.act_dim, max_episode_steps: spec.max_episode_steps };
    let mut state = checkpoint_state(replay, rng, checkpoint::WrittenFor::of(&run_config, &env));
    let t0 = Instant::now();
    let dir = checkpoint::write(&run_dir, learner.as_ref(), &mut state)?;
    let write_s = t0.elapsed().as_secs_f64();
    let bytes: u64 = std::fs::read_dir(&dir)?.filter_map(|e| e.ok()?.metadata().ok()).map(|m| m.len()).sum();
    let t0 = Instant::now();
    checkpoint::read(&dir)?;
    let read_s = t0.elapsed().as_secs_f64();
    std::fs::remove_dir_all(&run_dir)?;
    let transitions = match &state.data_path {
        checkpoint::DataPathState::Replay(r) => r.replay.len(),
        checkpoint::DataPathState::Segments => 0,
    };
    println!("checkpoint with a full buffer ({transitions} transitions): {:.1} MB, written (with fsync) in {write_s:.2} s, read and verified in {read_s:.2} s", bytes as f64 / 1e6);
    Ok(())
}
