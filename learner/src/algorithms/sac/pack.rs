//! Several SAC runs updated together, as `td3::pack` does for TD3: the actors and the twin
//! critics and their targets stacked (`stacked`), each of `Sac::update`'s matrix products once
//! for the K runs. Each run keeps its own `Sac` (optimizers, temperature and its optimizer,
//! gamma, tau, target entropy, log sigma range) and draws its samples' noise from its own
//! generator, in the order it would alone; what is per run and element-wise (alpha, gamma, the
//! log sigma clamp) is a [K, 1, 1] tensor of the runs' values.

use super::{LogStdRange, Passes, Sac, actor_gradients, sample_through};
use crate::algorithms::standard_normal;
use crate::algorithms::twin_critics::{TwinCritics, TwinStacks};
use crate::backprop::Layers;
use crate::figures::UpdateFigures;
use crate::networks::Mlp;
use crate::replay::Batch;
use crate::stacked::{Stack, StackedBatch, per_run};
use anyhow::Result;
use tch::Tensor;

/// The stacked networks of K SAC runs of one network shape.
pub struct SacPack {
    actor: Stack,
    twins: TwinStacks,
    /// Each run's gamma, [K, 1, 1].
    gamma: Tensor,
    log_std_range: LogStdRange,
    /// The passes, and the stacked batch they read, for batches of one size.
    passes: Option<(Passes, StackedBatch)>,
}

impl SacPack {
    /// Packs `runs` (one network shape): their networks move into the stacks with their values.
    pub fn new(runs: &mut [&mut Sac]) -> Result<Self> {
        let first = runs.first().ok_or_else(|| anyhow::anyhow!("a pack needs at least one run"))?;
        let (sizes, device) = (first.actor.mlp.sizes(), first.actor.device());
        for (k, run) in runs.iter().enumerate() {
            anyhow::ensure!(run.actor.mlp.sizes() == sizes, "the runs of a pack share one network shape (run.env, learner.hidden): run 0's actor is {sizes:?}, run {k}'s {:?}", run.actor.mlp.sizes());
        }
        let values = |value: fn(&Sac) -> f64| per_run(runs, device, value);
        let (gamma, lo, hi) = (values(|r| r.gamma), values(|r| r.settings.log_std_min), values(|r| r.settings.log_std_max));
        let actor = Stack::adopt(&mut runs.iter_mut().map(|r| &mut r.actor.mlp).collect::<Vec<&mut Mlp>>());
        let twins = TwinStacks::adopt(&mut runs.iter_mut().map(|r| &mut r.twins).collect::<Vec<_>>());
        Ok(Self { actor, twins, gamma, log_std_range: LogStdRange::PerRun(lo, hi), passes: None })
    }

    /// Runs in the pack.
    pub fn runs(&self) -> usize {
        self.actor.runs()
    }

    /// Whether `runs` are the pack's, in its order: each one's networks rows of the stacks.
    fn holds(&self, runs: &[&mut Sac]) -> bool {
        runs.len() == self.runs()
            && runs.iter().enumerate().all(|(k, r)| self.actor.values().get(k as i64).data_ptr() == r.actor.mlp.flat.values().data_ptr() && self.twins.holds(k, &r.twins))
    }

    fn ensure_passes(&mut self, rows: usize) {
        if self.passes.as_ref().is_none_or(|(p, _)| p.actor.rows() != rows) {
            let [obs_dim, .., outputs] = Layers::sizes(&self.actor);
            let batch = StackedBatch::new(self.runs(), rows, obs_dim, outputs / 2, self.gamma.device());
            self.passes = Some((Passes::new(rows, &self.actor, self.twins.first_critic()), batch));
        }
    }

    /// Each run's standard normal noise for its batch, drawn from its generator: [K, rows, act].
    fn noise(rngs: &mut [&mut dyn rand::RngCore], batch: &StackedBatch) -> Tensor {
        let [_, rows, act] = batch.action.size()[..] else { unreachable!("a stacked batch is [K, rows, act]") };
        Tensor::stack(&rngs.iter_mut().map(|rng| standard_normal(&mut **rng, rows, act, batch.action.device())).collect::<Vec<_>>(), 0)
    }

    /// One critic step of every run on the stacked batch: each run's soft TD targets with its
    /// next actions' noise from its generator, then both critics' Adam steps. Returns each
    /// run's first critic loss and mean Q.
    fn critic_step(&self, passes: &Passes, batch: &StackedBatch, alpha: &Tensor, runs: &mut [&mut Sac], rngs: &mut [&mut dyn rand::RngCore]) -> (Tensor, Tensor) {
        let next = sample_through(&passes.next_actor, &self.actor, &batch.next_obs, &Self::noise(rngs, batch), &self.log_std_range);
        let q_next = self.twins.target_min(&passes.twins, &batch.next_obs, &next.action) - next.log_prob * alpha;
        let y = &batch.reward + (1.0 - &batch.terminated) * q_next * &self.gamma;
        let mut twins: Vec<&mut TwinCritics> = runs.iter_mut().map(|r| &mut r.twins).collect();
        self.twins.step(&passes.twins, &batch.obs, &batch.action, &y, &mut twins)
    }

    /// One update of every run of the pack (`runs`, in its order; `rngs[k]` run k's generator)
    /// as `Sac::update` makes it for the run alone: critic steps on the earlier batches of
    /// `batches[k]` (every run the same number, all of one size); on the last, each run's
    /// temperature step, the critic step, the actor step through the updated critics and the
    /// soft updates of the targets. Returns each run's figures, in pack order.
    pub fn update(&mut self, runs: &mut [&mut Sac], batches: &[&[Batch]], rngs: &mut [&mut dyn rand::RngCore]) -> Vec<UpdateFigures> {
        assert!(self.holds(runs), "the pack's own runs, in its order");
        assert!(batches.len() == runs.len() && rngs.len() == runs.len(), "one list of batches and one generator per run of the pack");
        let (steps, rows) = StackedBatch::shape_of(batches);
        self.ensure_passes(rows);
        tch::no_grad(|| {
            let (passes, batch) = self.passes.as_ref().expect("made above");
            let alpha_now = |runs: &[&mut Sac]| Tensor::stack(&runs.iter().map(|r| r.alpha_now()).collect::<Vec<_>>(), 0).view([-1, 1, 1]);
            let fill = |step: usize| batch.fill(&batches.iter().map(|b| &b[step]).collect::<Vec<_>>(), false);
            for step in 0..steps - 1 {
                fill(step);
                let _ = self.critic_step(passes, batch, &alpha_now(runs), runs, rngs);
            }
            fill(steps - 1);
            let sample = sample_through(&passes.actor, &self.actor, &batch.obs, &Self::noise(rngs, batch), &self.log_std_range);
            let alpha = alpha_now(runs);
            for (k, run) in runs.iter_mut().enumerate() {
                if run.settings.alpha_lr > 0.0 {
                    run.temperature_step(&sample.log_prob.get(k as i64));
                }
            }
            let (critic_losses, mean_q) = self.critic_step(passes, batch, &alpha, runs, rngs);
            let critics = [self.twins.critic(0), self.twins.critic(1)];
            let actor_losses = actor_gradients(passes, &self.actor, critics, &batch.obs, &sample, &alpha);
            runs.iter_mut()
                .zip(batches)
                .enumerate()
                .map(|(k, (run, run_batches))| {
                    run.actor_opt.step(&mut run.actor.mlp.flat);
                    run.twins.soft_update(run.tau);
                    let at = k as i64;
                    let warmup_share = run_batches[steps - 1].warmup_share();
                    UpdateFigures { critic_loss: critic_losses.get(at), actor_loss: actor_losses.get(at), mean_q: mean_q.get(at), target_clipped_share: None, rates: None, warmup_share }
                })
                .collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::Algorithm;
    use crate::algorithms::sac::config::SacConfig;
    use crate::algorithms::testing::{assert_figures_close, assert_networks_close, copy_networks, random_buffer};
    use crate::q_max::QMax;
    use cocrit_protocol::config::LearnerSection;
    use cocrit_protocol::{ActorLayout, PolicyHead};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use tch::Device;

    fn layout() -> ActorLayout {
        ActorLayout::new(5, 32, 3).with_head(PolicyHead::SquashedGaussian)
    }

    /// Run k of three that differ in every setting a pack may hold apart; the third keeps its
    /// temperature fixed and clamps log sigma in a narrow range.
    fn run(k: usize) -> Sac {
        let learner = LearnerSection { gamma: [0.99, 0.95, 0.9][k], tau: [0.005, 0.01, 0.05][k], actor_lr: [3e-4, 1e-3, 1e-4][k], critic_lr: [3e-4, 1e-4, 1e-3][k], ..Default::default() };
        let settings = SacConfig { initial_alpha: [1.0, 0.2, 0.05][k], alpha_lr: [3e-4, 1e-3, 0.0][k], log_std_min: [-20.0, -5.0, -1.0][k], log_std_max: [2.0, 1.0, -0.5][k], ..Default::default() };
        tch::manual_seed(60 + k as i64);
        Sac::new(Device::Cpu, layout(), &learner, &settings)
    }

    #[test]
    fn a_packs_update_is_each_runs_own_update() {
        let _generator = crate::test_generator::hold();
        let buffers: Vec<_> = (0..3).map(|k| random_buffer(600, 5, 3, 70 + k)).collect();
        let batches: Vec<Vec<Batch>> = buffers.iter().map(|b| (0..2).map(|s| b.gather(&(s * 128 + 100..s * 128 + 228).collect::<Vec<_>>(), Device::Cpu)).collect()).collect();
        let batch_lists: Vec<&[Batch]> = batches.iter().map(Vec::as_slice).collect();
        let mut runs: Vec<Sac> = (0..3).map(run).collect();
        // The same runs alone, with the same values (tch's generator is shared with the tests
        // running beside this one) and generators.
        let mut alone: Vec<Sac> = (0..3).map(run).collect();
        for (single, packed) in alone.iter_mut().zip(&runs) {
            copy_networks(single, packed);
        }
        let mut rngs: Vec<ChaCha8Rng> = (0..3).map(|k| ChaCha8Rng::seed_from_u64(200 + k)).collect();
        let mut alone_rngs = rngs.clone();
        let fixed_alpha = runs[2].alpha();
        let mut runs: Vec<&mut Sac> = runs.iter_mut().collect();
        let mut pack = SacPack::new(&mut runs).unwrap();
        for update in 0..3 {
            let mut generators: Vec<&mut dyn rand::RngCore> = rngs.iter_mut().map(|r| r as &mut dyn rand::RngCore).collect();
            let packed = pack.update(&mut runs, &batch_lists, &mut generators);
            for (k, (single, figures)) in alone.iter_mut().zip(packed).enumerate() {
                let case = format!("run {k}, update {update}");
                let theirs = single.update(&batches[k], &QMax::default(), &mut alone_rngs[k]);
                assert_figures_close(&case, &figures, &theirs);
                let (a, b) = (runs[k].alpha(), single.alpha());
                assert!((a - b).abs() <= 1e-6 * b, "{case}: alpha {a} against {b}");
                assert_networks_close(&case, &*runs[k], single);
            }
        }
        assert_eq!(runs[2].alpha(), fixed_alpha, "a temperature held fixed stays");
        assert!((runs[0].alpha() - 1.0).abs() > 1e-4, "a temperature with a rate moves");
        // Each generator drew what the run alone drew.
        for (packed, single) in rngs.iter_mut().zip(&mut alone_rngs) {
            assert_eq!(rand::RngCore::next_u64(packed), rand::RngCore::next_u64(single));
        }
    }

    #[test]
    fn runs_of_other_shapes_are_not_packed() {
        let _generator = crate::test_generator::hold();
        let make = |hidden| Sac::new(Device::Cpu, ActorLayout::new(4, hidden, 2).with_head(PolicyHead::SquashedGaussian), &LearnerSection::default(), &SacConfig::default());
        let (mut a, mut b) = (make(16), make(32));
        let e = SacPack::new(&mut [&mut a, &mut b]).err().unwrap().to_string();
        assert!(e.contains("network shape"), "{e}");
    }
}
