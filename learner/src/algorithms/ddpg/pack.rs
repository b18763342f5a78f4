//! Several runs of one DDPG-family variant updated together: a pack of K runs (the seeds of a
//! cell, or the values of a sweep over settings that change no tensor's shape) whose networks
//! are stacked (`stacked`), so that one update of the pack runs each of `Ddpg::update`'s
//! matrix products once, batched over the K runs, instead of K times.
//!
//! Each run keeps its own `Ddpg`, wherever it lives (its networks are rows of the pack's
//! stacks; its optimizers, gamma, tau, compatible-critic weighting and baseline its own), and
//! its own batches and Q_max; the pack holds the stacks and the passes' buffers, and borrows the
//! runs for each update. What is per-run and element-wise (the TD targets' gamma and clip, the
//! compatible critic's rates, the losses) stays per run. A run's numbers are its own: a test
//! pins a pack's update to the K runs' own updates, and one shows a run gone non-finite leaves
//! the others untouched.

use super::Ddpg;
use crate::backprop::{ActorStepPasses, Layers, Pass, Wanted};
use crate::compatible::{self, RateFigures};
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet};
use crate::q_max::QMax;
use crate::replay::Batch;
use crate::stacked::{Stack, StackedBatch, per_run};
use anyhow::Result;
use cocrit_protocol::Algo;
use tch::{Kind, Tensor};

/// The buffers of a pack's update, for batches of one size (see `Ddpg`'s `Passes`).
struct StackedPasses {
    batch: StackedBatch,
    target_actor: Pass,
    target_critic: Pass,
    critic: Pass,
    actor_step: ActorStepPasses,
}

/// What a critic step of the pack leaves besides the gradients, per run.
struct CriticStep {
    losses: Vec<Tensor>,
    mean_q: Tensor,
    clipped_shares: Vec<Option<Tensor>>,
    rates: Vec<Option<RateFigures>>,
}

/// The stacked networks of K runs of one variant and one network shape, updated together.
pub struct DdpgPack {
    algo: Algo,
    actor: Stack,
    actor_target: Stack,
    critic: Stack,
    critic_target: Stack,
    /// Each run's gamma, [K, 1, 1].
    gamma: Tensor,
    /// Made for the first batch size seen, and again when it changes.
    passes: Option<StackedPasses>,
}

impl DdpgPack {
    /// Packs `runs` (one variant, one network shape; each as built or restored alone): their
    /// networks move into the stacks with their values. Every update takes the same runs, in
    /// this order.
    pub fn new(runs: &mut [&mut Ddpg]) -> Result<Self> {
        let first = runs.first().ok_or_else(|| anyhow::anyhow!("a pack needs at least one run"))?;
        let (algo, actor_sizes, critic_sizes, device) = (first.algo, first.actor.mlp.sizes(), first.critic.mlp.sizes(), first.actor.device());
        for (k, run) in runs.iter().enumerate() {
            anyhow::ensure!(run.algo == algo, "the runs of a pack share one algorithm: run 0 is {algo}, run {k} {}", run.algo);
            anyhow::ensure!(
                run.actor.mlp.sizes() == actor_sizes && run.critic.mlp.sizes() == critic_sizes,
                "the runs of a pack share one network shape (run.env, learner.hidden): run 0's actor is {actor_sizes:?}, run {k}'s {:?}",
                run.actor.mlp.sizes()
            );
        }
        let gamma = per_run(runs, device, |r| r.gamma);
        let mut stack = |pick: fn(&mut Ddpg) -> &mut crate::networks::Mlp| Stack::adopt(&mut runs.iter_mut().map(|r| pick(r)).collect::<Vec<_>>());
        let (actor, actor_target) = (stack(|r| &mut r.actor.mlp), stack(|r| &mut r.actor_target.mlp));
        let (critic, critic_target) = (stack(|r| &mut r.critic.mlp), stack(|r| &mut r.critic_target.mlp));
        Ok(Self { algo, actor, actor_target, critic, critic_target, gamma, passes: None })
    }

    pub fn algo(&self) -> Algo {
        self.algo
    }

    /// Runs in the pack.
    pub fn runs(&self) -> usize {
        self.actor.runs()
    }

    /// Whether `runs` are the pack's, in its order: each one's networks rows of the stacks.
    fn holds(&self, runs: &[&mut Ddpg]) -> bool {
        let row_of = |stack: &Stack, k: usize, net: &crate::networks::Mlp| stack.values().get(k as i64).data_ptr() == net.flat.values().data_ptr();
        runs.len() == self.runs()
            && runs.iter().enumerate().all(|(k, r)| row_of(&self.actor, k, &r.actor.mlp) && row_of(&self.critic, k, &r.critic.mlp) && row_of(&self.actor_target, k, &r.actor_target.mlp) && row_of(&self.critic_target, k, &r.critic_target.mlp))
    }

    /// The passes' buffers for batches of `rows`.
    fn ensure_passes(&mut self, rows: usize) {
        if self.passes.as_ref().is_none_or(|p| p.critic.rows() != rows) {
            let (k, device) = (self.runs(), self.gamma.device());
            let [obs_dim, .., act_dim] = Layers::sizes(&self.actor);
            let target_actor_rows = if self.algo().compatible_critic() { 2 * rows } else { rows };
            self.passes = Some(StackedPasses {
                batch: StackedBatch::new(k, rows, obs_dim, act_dim, device),
                target_actor: Pass::for_layers(target_actor_rows, &self.actor),
                target_critic: Pass::for_layers(rows, &self.critic),
                critic: Pass::for_layers(rows, &self.critic),
                actor_step: ActorStepPasses::new(rows, &self.actor, &self.critic),
            });
        }
    }

    /// The TD targets of the stacked batch, [K, rows, 1], each run's clipped to its Q_max where
    /// the variant says so, with each run's share clipped.
    fn targets(&self, passes: &StackedPasses, q_max: &[QMax]) -> (Tensor, Vec<Option<Tensor>>, Option<Tensor>) {
        let batch = &passes.batch;
        let b = passes.critic.rows() as i64;
        let (next_action, mu_target) = if self.algo().compatible_critic() {
            let both = passes.target_actor.forward(&self.actor_target, ActorNet::ACTIVATIONS, &batch.states);
            (both.narrow(1, b, b), Some(both.narrow(1, 0, b)))
        } else {
            (passes.target_actor.forward(&self.actor_target, ActorNet::ACTIVATIONS, &batch.next_obs).shallow_clone(), None)
        };
        let x = passes.target_critic.assemble_input(&[&batch.next_obs, &next_action]);
        let q_next = passes.target_critic.forward(&self.critic_target, CriticNet::ACTIVATIONS, x);
        // `td_target` with each run's gamma.
        let y = &batch.reward + (1.0 - &batch.terminated) * q_next * &self.gamma;
        if !self.algo().clips_to_q_max() || q_max.iter().all(|q| q.value().is_infinite()) {
            return (y, (0..self.runs()).map(|_| None).collect(), mu_target);
        }
        let bounds = Tensor::from_slice(&q_max.iter().map(|q| q.value() as f32).collect::<Vec<_>>()).view([-1, 1, 1]).to_device(y.device());
        let shares = y.gt_tensor(&bounds).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float) / b as f64;
        let shares = q_max.iter().enumerate().map(|(k, q)| q.value().is_finite().then(|| shares.get(k as i64))).collect();
        (y.minimum(&bounds), shares, mu_target)
    }

    /// Each run's critic loss on the stacked batch, the gradients written into the critics'
    /// gradient buffers; `mu` = each run's mu(s) on its states (compatible critic only).
    fn critic_gradients(&self, runs: &[&mut Ddpg], passes: &StackedPasses, batches: &[&Batch], q_max: &[QMax], mu: Option<&Tensor>) -> CriticStep {
        let (y, clipped_shares, mu_target) = self.targets(passes, q_max);
        let batch = &passes.batch;
        let x = passes.critic.assemble_input(&[&batch.obs, &batch.action]);
        let q = passes.critic.forward(&self.critic, CriticNet::ACTIVATIONS, x);
        let error = q - &y;
        let q_grad = &error * (2.0 / passes.critic.rows() as f64);
        let (losses, rates) = match (mu, &mu_target) {
            (Some(mu), Some(mu_target)) => runs
                .iter()
                .enumerate()
                .map(|(k, run)| {
                    let at = k as i64;
                    let rates = compatible::batch_rates(batches[k], &mu.get(at), &mu_target.get(at), run.baseline, &run.weighting);
                    let _ = q_grad.get(at).g_mul_(&compatible::row_weights(&rates.rates));
                    (compatible::weighted_critic_loss(&q.get(at), &y.get(at), &rates.rates), rates.figures)
                })
                .unzip(),
            _ => {
                let losses = error.square().mean_dim([1i64, 2].as_slice(), false, Kind::Float);
                ((0..runs.len() as i64).map(|k| losses.get(k)).collect(), (0..runs.len()).map(|_| None).collect())
            }
        };
        passes.critic.backward(&self.critic, CriticNet::ACTIVATIONS, x, &q_grad, Wanted::ParameterGradients);
        CriticStep { losses, mean_q: q.mean_dim([1i64, 2].as_slice(), false, Kind::Float), clipped_shares, rates }
    }

    /// One update of every run of the pack (`runs`, in its order): for each run, one critic
    /// step per batch of `batches[k]` (every run the same number of batches, all of one size),
    /// one actor step on the last of them, then both soft target updates, as `Ddpg::update`
    /// does for the run alone. Returns each run's figures, in pack order.
    pub fn update(&mut self, runs: &mut [&mut Ddpg], batches: &[&[Batch]], q_max: &[QMax]) -> Vec<UpdateFigures> {
        assert!(self.holds(runs), "the pack's own runs, in its order");
        assert!(batches.len() == runs.len() && q_max.len() == runs.len(), "one list of batches and one Q_max per run of the pack");
        let (steps, rows) = StackedBatch::shape_of(batches);
        self.ensure_passes(rows);
        let compatible = self.algo().compatible_critic();
        tch::no_grad(|| {
            let passes = self.passes.as_ref().expect("made above");
            let mut figures = Vec::with_capacity(runs.len());
            for step in 0..steps {
                let step_batches: Vec<&Batch> = batches.iter().map(|b| &b[step]).collect();
                passes.batch.fill(&step_batches, compatible);
                let last = step + 1 == steps;
                // mu(s) for the energies and the actor step: the critic step does not change
                // the actors, so both read the same actions.
                let mu = (compatible || last).then(|| passes.actor_step.forward_actor(&self.actor, &passes.batch.obs).shallow_clone());
                let critic_step = self.critic_gradients(runs, passes, &step_batches, q_max, mu.as_ref().filter(|_| compatible));
                for run in runs.iter_mut() {
                    run.critic_opt.step(&mut run.critic.mlp.flat);
                }
                if !last {
                    continue;
                }
                // Through the updated critics.
                let actor_losses = passes.actor_step.actor_gradients(&self.actor, &self.critic, &passes.batch.obs);
                for run in runs.iter_mut() {
                    run.actor_opt.step(&mut run.actor.mlp.flat);
                    run.actor_target.mlp.soft_update_from(&run.actor.mlp, run.tau);
                    run.critic_target.mlp.soft_update_from(&run.critic.mlp, run.tau);
                }
                let CriticStep { losses, mean_q, clipped_shares, rates } = critic_step;
                for (k, ((loss, share), rates)) in losses.into_iter().zip(clipped_shares).zip(rates).enumerate() {
                    let at = k as i64;
                    figures.push(UpdateFigures { mean_q: mean_q.get(at), critic_loss: loss, actor_loss: actor_losses.get(at), target_clipped_share: share, rates, warmup_share: step_batches[k].warmup_share() });
                }
            }
            figures
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::ddpg::config::DdpgConfig;
    use crate::algorithms::testing::{assert_networks_close, copy_networks, random_buffer};
    use crate::algorithms::Checkpointed;
    use crate::figures::{FigureLog, PeriodFigures};
    use cocrit_protocol::config::LearnerSection;
    use cocrit_protocol::{ActorLayout, EpisodeSummary};
    use tch::Device;

    /// Run k of three that differ in every setting a pack may hold apart: their networks'
    /// starts, gamma, tau, learning rates, the compatible critic's lambda and baseline.
    fn run(k: usize, algo: Algo, layout: ActorLayout, buffer: &crate::replay::ReplayBuffer) -> Ddpg {
        let learner = LearnerSection { gamma: [0.99, 0.95, 0.9][k], tau: [0.005, 0.01, 0.05][k], actor_lr: [3e-4, 1e-3, 1e-4][k], critic_lr: [3e-4, 1e-4, 1e-3][k], ..Default::default() };
        let settings = DdpgConfig { compat_lambda: [0.7, 0.3, 1.0][k], ..Default::default() };
        tch::manual_seed(40 + k as i64);
        let mut run = Ddpg::new(Device::Cpu, layout, &learner, &settings, algo).unwrap();
        run.recompute_baseline(buffer);
        run
    }

    /// Q_max of the three runs: none yet for the first.
    fn bounds() -> Vec<QMax> {
        [None, Some(3.0), Some(5.0)]
            .map(|bound| {
                let mut q = QMax::default();
                if let Some(max_discounted_return) = bound {
                    q.observe(&EpisodeSummary { max_discounted_return, ..Default::default() });
                }
                q
            })
            .to_vec()
    }

    /// Run k again, with the values of `original`'s networks (tch's generator is shared with
    /// the tests running beside this one, so seeding it twice need not give the same draws).
    fn copy_of(k: usize, original: &Ddpg, layout: ActorLayout, buffer: &crate::replay::ReplayBuffer) -> Ddpg {
        let mut copy = run(k, original.algo, layout, buffer);
        copy_networks(&mut copy, original);
        copy.baseline = original.baseline;
        copy
    }

    fn read(figures: UpdateFigures) -> PeriodFigures {
        let mut log = FigureLog::new(Device::Cpu);
        log.record(&figures);
        log.read()
    }

    #[test]
    fn a_packs_update_is_each_runs_own_update() {
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(5, 32, 3);
        let buffers: Vec<_> = (0..3).map(|k| random_buffer(600, 5, 3, 50 + k)).collect();
        // Two critic steps per update, on batches of each run's own buffer.
        let batches: Vec<Vec<Batch>> = buffers.iter().map(|b| (0..2).map(|s| b.gather(&(s * 128 + 100..s * 128 + 228).collect::<Vec<_>>(), Device::Cpu)).collect()).collect();
        let batch_lists: Vec<&[Batch]> = batches.iter().map(Vec::as_slice).collect();
        for algo in Algo::DDPG_FAMILY {
            let q_max = bounds();
            let mut runs: Vec<Ddpg> = buffers.iter().enumerate().map(|(k, b)| run(k, algo, layout, b)).collect();
            let mut alone: Vec<Ddpg> = runs.iter().enumerate().map(|(k, r)| copy_of(k, r, layout, &buffers[k])).collect();
            let mut runs: Vec<&mut Ddpg> = runs.iter_mut().collect();
            let mut pack = DdpgPack::new(&mut runs).unwrap();
            for update in 0..3 {
                let packed = pack.update(&mut runs, &batch_lists, &q_max);
                for (k, (single, figures)) in alone.iter_mut().zip(packed).enumerate() {
                    let case = format!("{algo}, run {k}, update {update}");
                    let (ours, theirs) = (read(figures), read(single.update(&batches[k], &q_max[k])));
                    for (what, a, b) in [("critic loss", ours.critic_loss, theirs.critic_loss), ("actor loss", ours.actor_loss, theirs.actor_loss), ("mean Q", ours.mean_q, theirs.mean_q), ("clipped share", ours.target_clipped_share, theirs.target_clipped_share)] {
                        assert!((a - b).abs() <= 1e-5 * b.abs().max(1e-3), "{case}: {what} {a} against {b}");
                    }
                    assert_eq!(ours.rates.is_some(), theirs.rates.is_some(), "{case}");
                    if let (Some(a), Some(b)) = (ours.rates, theirs.rates) {
                        assert!((a.mean - b.mean).abs() <= 1e-5 && a.clipped_high == b.clipped_high, "{case}: rates {a:?} against {b:?}");
                    }
                    assert_networks_close(&case, &*runs[k], single);
                }
            }
        }
    }

    #[test]
    fn a_run_gone_non_finite_leaves_the_others_untouched() {
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(5, 32, 3);
        let buffers: Vec<_> = (0..3).map(|k| random_buffer(300, 5, 3, 60 + k)).collect();
        let batches: Vec<Vec<Batch>> = buffers.iter().map(|b| vec![b.gather(&(0..128).collect::<Vec<_>>(), Device::Cpu)]).collect();
        let batch_lists: Vec<&[Batch]> = batches.iter().map(Vec::as_slice).collect();
        let q_max = bounds();
        for algo in [Algo::Ddpg, Algo::DdpgCos] {
            let mut runs: Vec<Ddpg> = buffers.iter().enumerate().map(|(k, b)| run(k, algo, layout, b)).collect();
            let mut alone: Vec<Ddpg> = runs.iter().enumerate().map(|(k, r)| copy_of(k, r, layout, &buffers[k])).collect();
            let mut runs: Vec<&mut Ddpg> = runs.iter_mut().collect();
            let mut pack = DdpgPack::new(&mut runs).unwrap();
            // Run 1's critic blows up: NaN in its first weight.
            let _ = tch::no_grad(|| runs[1].critic.mlp.flat.values().narrow(0, 0, 1).fill_(f64::NAN));
            let figures: Vec<PeriodFigures> = pack.update(&mut runs, &batch_lists, &q_max).into_iter().map(read).collect();
            assert!(figures[1].critic_loss.is_nan(), "{algo}: the blown-up run's loss says so: {:?}", figures[1]);
            for k in [0, 2] {
                let theirs = read(alone[k].update(&batches[k], &q_max[k]));
                assert!(figures[k].critic_loss.is_finite() && (figures[k].critic_loss - theirs.critic_loss).abs() <= 1e-5 * theirs.critic_loss.abs(), "{algo}, run {k}");
                for ((name, a), (_, b)) in runs[k].networks().into_iter().zip(alone[k].networks()) {
                    let diff = (a.flat.values() - b.flat.values()).abs().max().double_value(&[]);
                    assert!(diff <= 1e-6, "{algo}, run {k}: {name} moved by the blown-up run ({diff})");
                }
            }
        }
    }

    #[test]
    fn runs_of_other_variants_or_shapes_are_not_packed() {
        let _generator = crate::test_generator::hold();
        let make = |algo, hidden| Ddpg::new(Device::Cpu, ActorLayout::new(4, hidden, 2), &LearnerSection::default(), &DdpgConfig::default(), algo).unwrap();
        let pack = |mut runs: Vec<Ddpg>| DdpgPack::new(&mut runs.iter_mut().collect::<Vec<_>>()).err().map(|e| e.to_string());
        let e = pack(vec![make(Algo::Ddpg, 16), make(Algo::DdpgCos, 16)]).unwrap();
        assert!(e.contains("one algorithm") && e.contains("ddpg-cos"), "{e}");
        let e = pack(vec![make(Algo::Ddpg, 16), make(Algo::Ddpg, 32)]).unwrap();
        assert!(e.contains("network shape") && e.contains("learner.hidden"), "{e}");
        assert!(pack(Vec::new()).is_some());
    }

    #[test]
    #[should_panic(expected = "the pack's own runs")]
    fn an_update_refuses_runs_that_are_not_the_packs() {
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(4, 16, 2);
        let make = || Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), &DdpgConfig::default(), Algo::Ddpg).unwrap();
        let (mut a, mut b, mut stranger) = (make(), make(), make());
        let mut pack = DdpgPack::new(&mut [&mut a, &mut b]).unwrap();
        let buffer = random_buffer(64, 4, 2, 70);
        let batches = [vec![buffer.gather(&(0..32).collect::<Vec<_>>(), Device::Cpu)], vec![buffer.gather(&(32..64).collect::<Vec<_>>(), Device::Cpu)]];
        pack.update(&mut [&mut a, &mut stranger], &[&batches[0], &batches[1]], &[QMax::default(), QMax::default()]);
    }
}
