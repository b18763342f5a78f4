//! One learner process for a pack of runs: the seeds of a cell, or the values of a sweep over
//! settings that change no tensor's shape. Each run is a run of its own, as if alone: its run
//! dir and files, its ports (so its own actors and evaluator), replay buffer, Q_max, generators,
//! checkpoints and summary. What they share is the process and the update: the runs are split
//! into `learner.threads` shares, each trained on a thread of its own by a [`PackLearner`];
//! within a share, whenever every run still training owes an update, one update of all of them
//! runs in batched kernels (`algorithms::ddpg::pack`, `algorithms::td3::pack`,
//! `algorithms::sac::pack`); otherwise the runs that owe one update alone (in lockstep they wait
//! for each other instead, so that a share's runs always update together and a rerun repeats
//! them). A run whose losses go non-finite is stopped there, its summary saying why, while the
//! others go on; a run whose steps are in finishes while the others go on.

use super::{Ending, IDLE_WAIT, Learner, Served, ServicePorts};
use crate::algorithms::Algorithm;
use crate::algorithms::ddpg::{Ddpg, pack::DdpgPack};
use crate::algorithms::sac::{Sac, pack::SacPack};
use crate::algorithms::td3::{Td3, pack::Td3Pack};
use crate::checkpoint;
use crate::data_path::{DataPath, replay::ReplayPath};
use crate::figures::UpdateFigures;
use crate::q_max::QMax;
use crate::replay::Batch;
use crate::shell::{CannotStart, Ports};
use rand_chacha::ChaCha8Rng;
use anyhow::{Context, Result};
use cocrit_protocol::messages::TransitionHeader;
use cocrit_protocol::services::RunServices;
use cocrit_protocol::{Algo, PackUpdate, RunConfig};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// A run of a pack: its name (its run dir's), its learner until it has finished, and how its
/// training ended once it has.
pub struct Member<X: Ports<Input = TransitionHeader>> {
    pub name: String,
    learner: Option<Learner<ReplayPath, X>>,
    span: tracing::Span,
    ending: Option<Ending>,
}

impl<X: Ports<Input = TransitionHeader>> Member<X> {
    pub fn new(name: String, learner: Learner<ReplayPath, X>) -> Self {
        let span = tracing::info_span!("run", name = %name);
        Self { name, learner: Some(learner), span, ending: None }
    }

    fn training(&self) -> bool {
        self.ending.is_none()
    }

    fn learner(&mut self) -> &mut Learner<ReplayPath, X> {
        self.learner.as_mut().expect("a member trains until it has finished")
    }
}

/// The batched update of the runs of a pack still training: their algorithm's pack.
trait JointUpdate {
    /// Runs it updates together.
    fn runs(&self) -> usize;
    /// One update of its runs, from what `work` holds of them (in the pack's order).
    fn update(&mut self, work: JointWork<'_>) -> Vec<UpdateFigures>;
}

impl JointUpdate for DdpgPack {
    fn runs(&self) -> usize {
        DdpgPack::runs(self)
    }

    fn update(&mut self, work: JointWork<'_>) -> Vec<UpdateFigures> {
        let (mut runs, batches, q_max, _) = work.parts::<Ddpg>();
        DdpgPack::update(self, &mut runs, &batches.iter().map(Vec::as_slice).collect::<Vec<_>>(), &q_max)
    }
}

impl JointUpdate for Td3Pack {
    fn runs(&self) -> usize {
        Td3Pack::runs(self)
    }

    fn update(&mut self, work: JointWork<'_>) -> Vec<UpdateFigures> {
        let (mut runs, batches, _, mut rngs) = work.parts::<Td3>();
        Td3Pack::update(self, &mut runs, &batches.iter().map(Vec::as_slice).collect::<Vec<_>>(), &mut rngs)
    }
}

impl JointUpdate for SacPack {
    fn runs(&self) -> usize {
        SacPack::runs(self)
    }

    fn update(&mut self, work: JointWork<'_>) -> Vec<UpdateFigures> {
        let (mut runs, batches, _, mut rngs) = work.parts::<Sac>();
        SacPack::update(self, &mut runs, &batches.iter().map(Vec::as_slice).collect::<Vec<_>>(), &mut rngs)
    }
}

/// The batched update of `algos` (in this order), or None where their algorithm does not pack
/// (or the runs cannot, as when TD3 runs have taken different numbers of critic steps).
fn joint_update_of(mut algos: Vec<&mut dyn Algorithm>) -> Option<Box<dyn JointUpdate>> {
    fn all<'a, A: 'static>(algos: &'a mut [&mut dyn Algorithm]) -> Option<Vec<&'a mut A>> {
        algos.iter_mut().map(|a| a.as_any_mut().downcast_mut::<A>()).collect()
    }
    let packed: Result<Box<dyn JointUpdate>> = if let Some(mut runs) = all::<Ddpg>(&mut algos) {
        DdpgPack::new(&mut runs).map(|pack| Box::new(pack) as _)
    } else if let Some(mut runs) = all::<Td3>(&mut algos) {
        Td3Pack::new(&mut runs).map(|pack| Box::new(pack) as _)
    } else if let Some(mut runs) = all::<Sac>(&mut algos) {
        SacPack::new(&mut runs).map(|pack| Box::new(pack) as _)
    } else {
        return None;
    };
    packed.map_err(|e| tracing::warn!("the runs update one at a time: {e:#}")).ok()
}

/// The algorithms a pack updates together; the others' runs are refused a pack (they would
/// gain nothing from sharing a process but the memory of K-1 libtorch).
pub const PACKED_ALGORITHMS: [Algo; 6] = [Algo::Ddpg, Algo::DdpgC, Algo::DdpgOs, Algo::DdpgCos, Algo::Td3, Algo::Sac];

/// Checks that `configs` make a pack: an algorithm that packs, and one env, algorithm,
/// network shape, device, step budget and lockstep mode for all.
pub fn check(configs: &[(PathBuf, RunConfig)]) -> Result<()> {
    let (first_dir, first) = configs.first().context("a pack needs at least one run")?;
    let algo = first.run.algo;
    anyhow::ensure!(PACKED_ALGORITHMS.contains(&algo), "{algo} does not train in packs; these do: {}", PACKED_ALGORITHMS.map(Algo::name).join(", "));
    for (dir, config) in &configs[1..] {
        let same = |what: &str, a: String, b: String| -> Result<()> {
            anyhow::ensure!(a == b, "the runs of a pack share `{what}`: {} has {a}, {} has {b}", first_dir.display(), dir.display());
            Ok(())
        };
        same("run.env", first.run.env.clone(), config.run.env.clone())?;
        same("run.algo", algo.to_string(), config.run.algo.to_string())?;
        same("run.steps", first.run.steps.to_string(), config.run.steps.to_string())?;
        same("run.lockstep", first.run.lockstep.to_string(), config.run.lockstep.to_string())?;
        same("learner.hidden", first.learner.hidden.to_string(), config.learner.hidden.to_string())?;
        same("learner.device", format!("{:?}", first.learner.device), format!("{:?}", config.learner.device))?;
        same("learner.threads", first.learner.threads.to_string(), config.learner.threads.to_string())?;
        same("learner.pack_update", format!("{:?}", first.learner.pack_update), format!("{:?}", config.learner.pack_update))?;
    }
    Ok(())
}

/// Serializes the building of runs' networks, which draw from tch's one generator.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs the pack of the runs in `configs` (run dirs with their configs, in pack order) to the
/// end of every run. With `resume`, each run that has checkpoints continues from its newest
/// valid one (a run of the pack cut off before its first starts afresh).
///
/// `learner.threads` splits the runs into as many shares of as equal sizes as can be, in pack
/// order, each trained by a pack of its own on a thread of its own (its runs' ports, updates and
/// files all on that thread, libtorch's own pool at one thread): the threads never wait for
/// each other. A stop (Ctrl-C, SIGTERM: one thread sees it) or a thread that fails stops every
/// thread where it is, each run checkpointed.
pub fn run(configs: &[(PathBuf, RunConfig)], epoch: u32, resume: bool) -> Result<()> {
    check(configs).context(CannotStart)?;
    let first = &configs[0].1;
    let lc = &first.learner;
    crate::denormals::flush_to_zero();
    tch::set_num_threads(1);
    let device = crate::device::resolve(lc.device).context(CannotStart)?;
    let (lockstep, batched) = (first.run.lockstep, lc.pack_update == PackUpdate::Batched);
    let shares = lc.threads.clamp(1, configs.len());
    let progress = indicatif::MultiProgress::new();
    let stop = AtomicBool::new(false);
    let train_share = |share: &[(PathBuf, RunConfig)]| -> Result<()> {
        // The flush is a per-thread setting of the FPU (see `denormals`).
        crate::denormals::flush_to_zero();
        let result = members(share, epoch, resume, device).and_then(|members| {
            let mut pack = PackLearner::new(members, lockstep, batched);
            pack.show_progress(&progress);
            pack.train(&stop)
        });
        if result.is_err() {
            stop.store(true, Ordering::Relaxed);
        }
        result
    };
    let results: Vec<Result<()>> = std::thread::scope(|scope| {
        let train_share = &train_share;
        let threads: Vec<_> = (1..shares).map(|i| &configs[i * configs.len() / shares..(i + 1) * configs.len() / shares]).map(|share| scope.spawn(move || train_share(share))).collect();
        let mut results = vec![train_share(&configs[..configs.len() / shares])];
        results.extend(threads.into_iter().map(|t| t.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a thread of the pack's learner panicked")))));
        results
    });
    results.into_iter().collect()
}

/// The members of a pack for `configs`, each run's learner started as it would start alone.
fn members(configs: &[(PathBuf, RunConfig)], epoch: u32, resume: bool, device: tch::Device) -> Result<Vec<Member<ServicePorts<TransitionHeader>>>> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut members = Vec::with_capacity(configs.len());
    for (run_dir, config) in configs {
        let env = crate::env_shape(config).context(CannotStart)?;
        let layout = config.actor_layout(env.obs_dim, env.act_dim);
        let name = run_dir.file_name().and_then(|n| n.to_str()).unwrap_or("run").to_string();
        let learner = tracing::info_span!("run", name = %name).in_scope(|| -> Result<_> {
            let ports = ServicePorts::open(run_dir, layout.param_count(), RunServices::transitions)?;
            let path = {
                // Each run's networks start as they would alone: from tch's generator, seeded
                // with its seed.
                let _generator = GENERATOR.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
                tch::manual_seed(config.run.seed as i64);
                ReplayPath::new(device, layout, config, &env)?
            };
            let resume = resume && !checkpoint::list(run_dir)?.is_empty();
            let actors = config.run.actors.resolve(cores);
            Learner::start(run_dir, config, epoch, resume, env, actors, path, ports)
        })?;
        members.push(Member::new(name, learner));
    }
    Ok(members)
}

/// What a joint update takes of its runs.
struct JointWork<'a> {
    algos: Vec<&'a mut dyn Algorithm>,
    batches: Vec<Vec<Batch>>,
    q_max: Vec<QMax>,
    rngs: Vec<&'a mut ChaCha8Rng>,
}

impl<'a> JointWork<'a> {
    /// The runs' algorithms as the pack's `A`, their batches, Q_max and generators.
    #[allow(clippy::type_complexity)]
    fn parts<A: 'static>(self) -> (Vec<&'a mut A>, Vec<Vec<Batch>>, Vec<QMax>, Vec<&'a mut dyn rand::RngCore>) {
        let algos = self.algos.into_iter().map(|a| a.as_any_mut().downcast_mut::<A>().expect("the pack's algorithm")).collect();
        let rngs = self.rngs.into_iter().map(|r| r as &mut dyn rand::RngCore).collect();
        (algos, self.batches, self.q_max, rngs)
    }
}

/// The loop of a pack's learner (of one thread's share of its runs).
pub struct PackLearner<X: Ports<Input = TransitionHeader>> {
    pub members: Vec<Member<X>>,
    /// The batched update of the members still training (made again when one finishes); None
    /// where they update one at a time.
    joint: Option<Box<dyn JointUpdate>>,
    /// Members that owe an update wait for the others to owe one too (lockstep runs).
    wait_for_each_other: bool,
    /// Whether the runs update together (`learner.pack_update = "batched"`), or each alone.
    batched: bool,
    /// Which member's ports the next idle wait is on.
    round: usize,
    /// Updates made together (one a round, of all runs training), and updates of a run alone.
    pub joint_updates: u64,
    pub single_updates: u64,
}

impl<X: Ports<Input = TransitionHeader>> PackLearner<X> {
    /// The pack of `members`; `batched`: whether they update together where they can.
    pub fn new(members: Vec<Member<X>>, lockstep: bool, batched: bool) -> Self {
        let mut pack = Self { members, joint: None, wait_for_each_other: lockstep, batched, round: 0, joint_updates: 0, single_updates: 0 };
        pack.repack();
        pack
    }

    /// One progress bar a run in `group`, each with its latest test return, where stderr is a
    /// terminal.
    fn show_progress(&mut self, group: &indicatif::MultiProgress) {
        for member in &mut self.members {
            let name = member.name.clone();
            member.learner().shell.log.show_in(group, &name);
        }
    }

    /// How many runs still training update together, where they do.
    pub fn packed(&self) -> Option<usize> {
        self.joint.as_ref().map(|joint| joint.runs())
    }

    /// Packs the members still training, in pack order.
    fn repack(&mut self) {
        self.joint = None;
        let training: Vec<usize> = (0..self.members.len()).filter(|&i| self.members[i].training()).collect();
        if !self.batched || training.len() < 2 {
            return;
        }
        let algos = self.members.iter_mut().filter(|m| m.training()).map(|m| m.learner().path.update_parts().0).collect();
        self.joint = joint_update_of(algos);
        tracing::info!(training = training.len(), packed = self.packed().unwrap_or(0), "the pack's runs");
    }

    /// Trains every run to its end and finishes it; stops each where it is (checkpointed) when a
    /// stop is requested of this pack's runs or `stop` is set (by the other threads' packs of
    /// the process), and then sets `stop` for them.
    pub fn train(&mut self, stop: &AtomicBool) -> Result<()> {
        while self.members.iter().any(Member::training) {
            if stop.load(Ordering::Relaxed) || self.members.iter_mut().any(|m| m.training() && m.learner().shell.ports.stop_requested()) {
                stop.store(true, Ordering::Relaxed);
                for member in self.members.iter_mut().filter(|m| m.training()) {
                    member.ending = Some(Ending::Interrupted);
                }
                break;
            }
            let ended = self.round_of_work()?;
            if !ended.is_empty() {
                for i in ended {
                    let member = &mut self.members[i];
                    let _span = member.span.clone().entered();
                    let ending = member.ending.clone().expect("ended");
                    member.learner.take().expect("finished once").finish(ending)?;
                }
                self.repack();
            }
        }
        for member in &mut self.members {
            if let Some(learner) = member.learner.take() {
                let _span = member.span.clone().entered();
                learner.finish(member.ending.clone().unwrap_or(Ending::Interrupted))?;
            }
        }
        tracing::info!(together = self.joint_updates, alone = self.single_updates, "the pack's updates");
        Ok(())
    }

    /// One round over the members: the reports that came in, then one batched update where
    /// every run owes one, else for each run an update it owes or the input that came; returns
    /// the members whose training ended in it.
    fn round_of_work(&mut self) -> Result<Vec<usize>> {
        for member in self.members.iter_mut().filter(|m| m.training()) {
            let _span = member.span.enter();
            member.learner.as_mut().expect("training").take_reports()?;
        }
        let owing: Vec<bool> = self.members.iter().map(|m| m.training() && m.learner.as_ref().is_some_and(|l| l.path.owes_update(&l.shell))).collect();
        let training = self.members.iter().filter(|m| m.training()).count();
        if self.joint.is_some() && owing.iter().filter(|&&o| o).count() == training {
            self.joint_update()?;
            return Ok(Vec::new());
        }
        let (mut busy, mut ended) = (false, Vec::new());
        let wait = self.wait_for_each_other && self.joint.is_some();
        for (i, member) in self.members.iter_mut().enumerate().filter(|(_, m)| m.training()) {
            let _span = member.span.clone().entered();
            let learner = member.learner();
            if owing[i] {
                if !wait {
                    learner.path.update(&mut learner.shell)?;
                    self.single_updates += 1;
                    busy = true;
                }
                continue;
            }
            learner.path.acknowledge(&mut learner.shell)?;
            let served = learner.serve()?;
            busy |= served == Served::Took;
            let stopped = learner.path.stopped_because();
            member.ending = match served {
                Served::Done => Some(Ending::Completed),
                _ => stopped.map(Ending::Stopped),
            };
            if member.ending.is_some() {
                ended.push(i);
            }
        }
        if !busy && ended.is_empty() {
            let waiting: Vec<usize> = (0..self.members.len()).filter(|&i| self.members[i].training()).collect();
            self.round = (self.round + 1) % waiting.len();
            let learner = self.members[waiting[self.round]].learner();
            learner.shell.ports.wait(IDLE_WAIT / waiting.len() as u32)?;
        }
        Ok(ended)
    }

    /// One batched update of every run still training.
    fn joint_update(&mut self) -> Result<()> {
        let Self { members, joint, .. } = self;
        let joint = joint.as_mut().expect("a pack that updates together");
        let mut work = JointWork { algos: Vec::new(), batches: Vec::new(), q_max: Vec::new(), rngs: Vec::new() };
        let mut indices = Vec::new();
        for (index, member) in members.iter_mut().enumerate().filter(|(_, m)| m.training()) {
            let Learner { shell, path } = member.learner.as_mut().expect("training");
            path.prepare_update(shell);
            let (algo, batches, q_max) = path.update_parts();
            work.algos.push(algo);
            work.batches.push(batches.iter().map(Batch::shallow_clone).collect());
            work.q_max.push(q_max);
            work.rngs.push(&mut shell.rng);
            indices.push(index);
        }
        let t0 = Instant::now();
        let figures = joint.update(work);
        self.joint_updates += 1;
        let share = t0.elapsed() / figures.len() as u32;
        for (index, figures) in indices.into_iter().zip(figures) {
            let member = &mut self.members[index];
            let _span = member.span.enter();
            let learner = member.learner.as_mut().expect("training");
            learner.path.record_update(&mut learner.shell, &figures, t0, share)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shell::memory_ports::MemoryPorts;
    use crate::shell::tests::{csv_column, queue_batches, replay_config, replay_learner, temp_run_dir};
    use std::path::Path;

    /// The actor's and critic's final values of the run in `dir`.
    fn final_networks(dir: &Path) -> Vec<Vec<f32>> {
        ["actor", "critic"]
            .iter()
            .map(|name| {
                let mut tensors = tch::Tensor::read_safetensors(dir.join(format!("networks/{name}.safetensors"))).unwrap();
                tensors.sort_by(|a, b| a.0.cmp(&b.0));
                tensors.iter().flat_map(|(_, t)| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()).collect()
            })
            .collect()
    }

    fn run_alone(dir: &Path, config: &RunConfig, seed: i64) {
        let mut learner = replay_learner(dir, config, false, seed);
        let env = learner.shell.env.clone();
        queue_batches(&mut learner.shell.ports, &env, 10);
        assert_eq!(learner.run().unwrap(), Ending::Completed);
    }

    #[test]
    fn a_lockstep_pack_updates_its_runs_together_each_as_alone_and_a_run_gone_non_finite_is_stopped_while_the_others_go_on() {
        let _generator = crate::test_generator::hold();
        let root = temp_run_dir("pack");
        // Three DDPG-COS runs of one shape that differ in seed, gamma and lambda; the second's
        // critic learning rate sends its losses to infinity.
        let mut configs: Vec<RunConfig> = (0..3).map(|_| replay_config(100)).collect();
        for (k, config) in configs.iter_mut().enumerate() {
            config.run.algo = Algo::DdpgCos;
            config.run.seed = k as u64;
            config.learner.gamma = 0.9 + 0.03 * k as f64;
            *config = crate::algorithms::settings::resolve(config.clone()).unwrap();
            config.algorithm.insert("compat_lambda".into(), toml::Value::Float(0.2 + 0.3 * k as f64));
        }
        configs[1].learner.critic_lr = 1e30;
        let dirs: Vec<_> = (0..3).map(|k| (root.join(format!("s{k}")), root.join(format!("alone-s{k}")))).collect();
        let mut members = Vec::new();
        for (k, (packed, alone)) in dirs.iter().enumerate() {
            for dir in [packed, alone] {
                std::fs::create_dir_all(dir).unwrap();
            }
            if k != 1 {
                run_alone(alone, &configs[k], k as i64);
            }
            let mut learner: Learner<ReplayPath, MemoryPorts<TransitionHeader>> = replay_learner(packed, &configs[k], false, k as i64);
            let env = learner.shell.env.clone();
            queue_batches(&mut learner.shell.ports, &env, 10);
            members.push(Member::new(format!("s{k}"), learner));
        }
        let mut pack = PackLearner::new(members, true, true);
        assert_eq!(pack.packed(), Some(3));
        pack.train(&AtomicBool::new(false)).unwrap();
        // Lockstep: every update of the runs training was made together, 80 of each run.
        assert_eq!((pack.joint_updates, pack.single_updates), (80, 0));
        assert_eq!(pack.packed(), None, "none trains any more");
        let summary = |dir: &Path| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap() };
        let stopped = summary(&dirs[1].0);
        assert_eq!(stopped["completed"], false);
        let why = stopped["stopped_because"].as_str().unwrap();
        assert!(why.contains("non-finite") && why.contains("env step 50"), "{why}");
        assert!(checkpoint::list(&dirs[1].0).unwrap().iter().all(|c| !c.ends_with("ckpt-000000000100")), "no checkpoint of the state it ended in");
        for k in [0, 2] {
            let (packed, alone) = &dirs[k];
            let s = summary(packed);
            assert_eq!((s["completed"].as_bool(), s["updates"].as_u64(), s["stopped_because"].is_null()), (Some(true), Some(80), true), "run {k}");
            for column in ["env_steps", "updates"] {
                assert_eq!(csv_column(&packed.join("train.csv"), column), csv_column(&alone.join("train.csv"), column), "run {k}'s {column}");
            }
            let losses = |dir: &Path| -> Vec<f64> { csv_column(&dir.join("train.csv"), "critic_loss").iter().filter_map(|v| v.parse().ok()).filter(|v: &f64| v.is_finite()).collect() };
            let (ours, theirs) = (losses(packed), losses(alone));
            assert_eq!(ours.len(), theirs.len());
            for (a, b) in ours.iter().zip(&theirs) {
                assert!((a - b).abs() <= 1e-4 * b.abs().max(1e-3), "run {k}'s critic loss {a} packed, {b} alone");
            }
            for (net, (ours, theirs)) in final_networks(packed).iter().zip(final_networks(alone)).enumerate() {
                let scale = theirs.iter().fold(0f32, |m, v| m.max(v.abs()));
                let worst = ours.iter().zip(&theirs).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                assert!(worst <= 1e-4 * scale, "run {k}'s network {net}: {worst} apart at scale {scale}");
            }
        }
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_lockstep_pack_of_sac_runs_trains_each_as_it_would_alone() {
        let _generator = crate::test_generator::hold();
        let root = temp_run_dir("sac-pack");
        // Two SAC runs that differ in seed, tau and initial temperature.
        let configs: Vec<RunConfig> = (0..2)
            .map(|k| {
                let mut config = replay_config(100);
                config.run.algo = Algo::Sac;
                config.run.seed = 10 + k as u64;
                config.learner.tau = [0.005, 0.05][k];
                let mut config = crate::algorithms::settings::resolve(config).unwrap();
                config.algorithm.insert("initial_alpha".into(), toml::Value::Float([1.0, 0.1][k]));
                config
            })
            .collect();
        let mut members = Vec::new();
        for (k, config) in configs.iter().enumerate() {
            let (packed, alone) = (root.join(format!("s{k}")), root.join(format!("alone-s{k}")));
            for dir in [&packed, &alone] {
                std::fs::create_dir_all(dir).unwrap();
            }
            run_alone(&alone, config, k as i64);
            let mut learner: Learner<ReplayPath, MemoryPorts<TransitionHeader>> = replay_learner(&packed, config, false, k as i64);
            let env = learner.shell.env.clone();
            queue_batches(&mut learner.shell.ports, &env, 10);
            members.push(Member::new(format!("s{k}"), learner));
        }
        let mut pack = PackLearner::new(members, true, true);
        assert_eq!(pack.packed(), Some(2));
        pack.train(&AtomicBool::new(false)).unwrap();
        assert_eq!((pack.joint_updates, pack.single_updates), (80, 0));
        for k in 0..2 {
            let (packed, alone) = (root.join(format!("s{k}")), root.join(format!("alone-s{k}")));
            assert_eq!(csv_column(&packed.join("train.csv"), "updates"), csv_column(&alone.join("train.csv"), "updates"), "run {k}");
            for (net, (ours, theirs)) in final_networks(&packed).iter().zip(final_networks(&alone)).enumerate() {
                let scale = theirs.iter().fold(0f32, |m, v| m.max(v.abs()));
                let worst = ours.iter().zip(&theirs).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                assert!(worst <= 1e-4 * scale, "run {k}'s network {net}: {worst} apart at scale {scale}");
            }
        }
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn runs_that_cannot_share_a_learner_are_refused_with_the_field_named() {
        let (a, mut b) = (replay_config(100), replay_config(100));
        b.learner.hidden = 16;
        let e = check(&[(PathBuf::from("a"), a.clone()), (PathBuf::from("b"), b)]).unwrap_err().to_string();
        assert!(e.contains("learner.hidden") && e.contains("8") && e.contains("16"), "{e}");
        let mut d4pg = a.clone();
        d4pg.run.algo = Algo::D4pg;
        let e = check(&[(PathBuf::from("a"), d4pg.clone()), (PathBuf::from("b"), d4pg)]).unwrap_err().to_string();
        assert!(e.contains("d4pg does not train in packs") && e.contains("ddpg-cos") && e.contains("sac"), "{e}");
        check(&[(PathBuf::from("a"), a.clone()), (PathBuf::from("b"), a)]).unwrap();
    }
}
