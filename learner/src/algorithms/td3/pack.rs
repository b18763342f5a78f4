//! Several TD3 runs updated together, as `ddpg::pack` does for the DDPG family: the actors,
//! the twin critics and their targets stacked (`stacked`), each of `Td3::update`'s matrix
//! products once for the K runs. Each run keeps its own `Td3` (optimizers, gamma, tau, smoothing
//! noise and its clip, critic-step count) and draws its smoothing noise from its own generator,
//! in the order it would alone. The runs of a pack share the policy delay and their critic-step
//! count, so that their actor steps fall on the same updates.

use super::Td3;
use crate::algorithms::standard_normal;
use crate::algorithms::twin_critics::{TwinCritics, TwinPasses, TwinStacks};
use crate::backprop::{ActorStepPasses, Layers, Pass};
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, Mlp};
use crate::replay::Batch;
use crate::stacked::{Stack, StackedBatch, per_run};
use anyhow::Result;
use tch::Tensor;

/// The buffers of a pack's update, for batches of one size.
struct Passes {
    batch: StackedBatch,
    /// mu'(s').
    target_actor: Pass,
    twins: TwinPasses,
    /// mu(s) and Q1(s, mu(s)).
    actor_step: ActorStepPasses,
}

/// The stacked networks of K TD3 runs of one network shape and policy delay.
pub struct Td3Pack {
    actor: Stack,
    actor_target: Stack,
    twins: TwinStacks,
    /// Each run's gamma, smoothing noise scale and clip, [K, 1, 1].
    gamma: Tensor,
    policy_noise: Tensor,
    noise_clip: Tensor,
    passes: Option<Passes>,
}

impl Td3Pack {
    /// Packs `runs` (one network shape, one policy delay, one critic-step count): their
    /// networks move into the stacks with their values.
    pub fn new(runs: &mut [&mut Td3]) -> Result<Self> {
        let first = runs.first().ok_or_else(|| anyhow::anyhow!("a pack needs at least one run"))?;
        let (sizes, delay, steps, device) = (first.actor.mlp.sizes(), first.settings.policy_delay, first.critic_steps, first.actor.device());
        for (k, run) in runs.iter().enumerate() {
            anyhow::ensure!(run.actor.mlp.sizes() == sizes, "the runs of a pack share one network shape (run.env, learner.hidden): run 0's actor is {sizes:?}, run {k}'s {:?}", run.actor.mlp.sizes());
            anyhow::ensure!(run.settings.policy_delay == delay, "the runs of a pack share td3.policy_delay: run 0 has {delay}, run {k} {}", run.settings.policy_delay);
            anyhow::ensure!(run.critic_steps == steps, "the runs of a pack have taken as many critic steps: run 0 {steps}, run {k} {}", run.critic_steps);
        }
        let values = |value: fn(&Td3) -> f64| per_run(runs, device, value);
        let (gamma, policy_noise, noise_clip) = (values(|r| r.gamma), values(|r| r.settings.policy_noise), values(|r| r.settings.noise_clip));
        let mut stack = |pick: fn(&mut Td3) -> &mut Mlp| Stack::adopt(&mut runs.iter_mut().map(|r| pick(r)).collect::<Vec<_>>());
        let (actor, actor_target) = (stack(|r| &mut r.actor.mlp), stack(|r| &mut r.actor_target.mlp));
        let twins = TwinStacks::adopt(&mut runs.iter_mut().map(|r| &mut r.twins).collect::<Vec<_>>());
        Ok(Self { actor, actor_target, twins, gamma, policy_noise, noise_clip, passes: None })
    }

    /// Runs in the pack.
    pub fn runs(&self) -> usize {
        self.actor.runs()
    }

    /// Whether `runs` are the pack's, in its order: each one's networks rows of the stacks.
    fn holds(&self, runs: &[&mut Td3]) -> bool {
        let row_of = |stack: &Stack, k: usize, net: &Mlp| stack.values().get(k as i64).data_ptr() == net.flat.values().data_ptr();
        runs.len() == self.runs()
            && runs.iter().enumerate().all(|(k, r)| row_of(&self.actor, k, &r.actor.mlp) && row_of(&self.actor_target, k, &r.actor_target.mlp) && self.twins.holds(k, &r.twins))
    }

    fn ensure_passes(&mut self, rows: usize) {
        if self.passes.as_ref().is_none_or(|p| p.actor_step.rows() != rows) {
            let [obs_dim, .., act_dim] = Layers::sizes(&self.actor);
            self.passes = Some(Passes {
                batch: StackedBatch::new(self.runs(), rows, obs_dim, act_dim, self.gamma.device()),
                target_actor: Pass::for_layers(rows, &self.actor_target),
                twins: TwinPasses::new(rows, self.twins.first_critic()),
                actor_step: ActorStepPasses::new(rows, &self.actor, self.twins.first_critic()),
            });
        }
    }

    /// Each run's TD targets on the stacked batch with `noise` ([K, rows, act] ~ N(0, 1)):
    /// a' = clip(mu'(s') + clip(sigma noise, -c, c), -1, 1), y = r + gamma (1 - terminated)
    /// min(Q1', Q2')(s', a').
    fn targets(&self, passes: &Passes, noise: &Tensor) -> Tensor {
        let batch = &passes.batch;
        let mu_target = passes.target_actor.forward(&self.actor_target, ActorNet::ACTIVATIONS, &batch.next_obs);
        let smoothing = (noise * &self.policy_noise).maximum(&-&self.noise_clip).minimum(&self.noise_clip);
        let next_action = (mu_target + smoothing).clamp(-1.0, 1.0);
        let q_next = self.twins.target_min(&passes.twins, &batch.next_obs, &next_action);
        &batch.reward + (1.0 - &batch.terminated) * q_next * &self.gamma
    }

    /// One update of every run of the pack (`runs`, in its order; `rngs[k]` run k's generator):
    /// a critic step of both critics per batch of `batches[k]` (every run the same number, all
    /// of one size), and on the delayed steps an actor step on the last batch and the soft
    /// updates of all three targets, as `Td3::update` does for the run alone. Returns each
    /// run's figures, in pack order.
    pub fn update(&mut self, runs: &mut [&mut Td3], batches: &[&[Batch]], rngs: &mut [&mut dyn rand::RngCore]) -> Vec<UpdateFigures> {
        assert!(self.holds(runs), "the pack's own runs, in its order");
        assert!(batches.len() == runs.len() && rngs.len() == runs.len(), "one list of batches and one generator per run of the pack");
        let (steps, rows) = StackedBatch::shape_of(batches);
        self.ensure_passes(rows);
        let act_dim = batches[0][0].action.size()[1];
        tch::no_grad(|| {
            let passes = self.passes.as_ref().expect("made above");
            let (mut delayed_step_due, mut first_critic) = (false, None);
            for step in 0..steps {
                let step_batches: Vec<&Batch> = batches.iter().map(|b| &b[step]).collect();
                passes.batch.fill(&step_batches, false);
                let noise: Vec<Tensor> = rngs.iter_mut().map(|rng| standard_normal(&mut **rng, rows as i64, act_dim, self.gamma.device())).collect();
                let y = self.targets(passes, &Tensor::stack(&noise, 0));
                let mut twins: Vec<&mut TwinCritics> = runs.iter_mut().map(|r| &mut r.twins).collect();
                let figures = self.twins.step(&passes.twins, &passes.batch.obs, &passes.batch.action, &y, &mut twins);
                first_critic = Some(figures);
                for run in runs.iter_mut() {
                    run.critic_steps += 1;
                }
                delayed_step_due |= runs[0].critic_steps.is_multiple_of(runs[0].settings.policy_delay);
            }
            let (critic_losses, mean_q) = first_critic.expect("at least one batch per update");
            let last: Vec<&Batch> = batches.iter().map(|b| &b[steps - 1]).collect();
            if delayed_step_due {
                passes.actor_step.forward_actor(&self.actor, &passes.batch.obs);
                let losses = passes.actor_step.actor_gradients(&self.actor, self.twins.first_critic(), &passes.batch.obs);
                for (k, run) in runs.iter_mut().enumerate() {
                    run.actor_opt.step(&mut run.actor.mlp.flat);
                    run.actor_target.mlp.soft_update_from(&run.actor.mlp, run.tau);
                    run.twins.soft_update(run.tau);
                    run.actor_loss = Some(losses.get(k as i64));
                }
            }
            runs.iter_mut()
                .zip(&last)
                .enumerate()
                .map(|(k, (run, batch))| {
                    let actor_loss = match &run.actor_loss {
                        Some(loss) => loss.shallow_clone(),
                        None => {
                            let loss = run.actor_loss(&batch.obs);
                            run.actor_loss.insert(loss).shallow_clone()
                        }
                    };
                    let at = k as i64;
                    UpdateFigures { critic_loss: critic_losses.get(at), actor_loss, mean_q: mean_q.get(at), target_clipped_share: None, rates: None, warmup_share: batch.warmup_share() }
                })
                .collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::testing::{assert_figures_close, assert_networks_close, copy_networks, random_buffer};
    use crate::algorithms::td3::config::Td3Config;
    use crate::algorithms::Algorithm;
    use crate::q_max::QMax;
    use cocrit_protocol::config::LearnerSection;
    use cocrit_protocol::ActorLayout;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use tch::Device;

    /// Run k of three that differ in every setting a pack may hold apart.
    fn run(k: usize, layout: ActorLayout) -> Td3 {
        let learner = LearnerSection { gamma: [0.99, 0.95, 0.9][k], tau: [0.005, 0.01, 0.05][k], actor_lr: [3e-4, 1e-3, 1e-4][k], critic_lr: [3e-4, 1e-4, 1e-3][k], ..Default::default() };
        let settings = Td3Config { policy_noise: [0.2, 0.1, 0.3][k], noise_clip: [0.5, 0.2, 0.4][k], ..Default::default() };
        tch::manual_seed(80 + k as i64);
        Td3::new(Device::Cpu, layout, &learner, &settings)
    }

    #[test]
    fn a_packs_update_is_each_runs_own_update() {
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(5, 32, 3);
        let buffers: Vec<_> = (0..3).map(|k| random_buffer(600, 5, 3, 90 + k)).collect();
        let batches: Vec<Vec<Batch>> = buffers.iter().map(|b| (0..2).map(|s| b.gather(&(s * 128 + 100..s * 128 + 228).collect::<Vec<_>>(), Device::Cpu)).collect()).collect();
        let batch_lists: Vec<&[Batch]> = batches.iter().map(Vec::as_slice).collect();
        let mut runs: Vec<Td3> = (0..3).map(|k| run(k, layout)).collect();
        // The same runs alone, with the same values (tch's generator is shared with the tests
        // running beside this one) and generators.
        let mut alone: Vec<Td3> = (0..3).map(|k| run(k, layout)).collect();
        for (single, packed) in alone.iter_mut().zip(&runs) {
            copy_networks(single, packed);
        }
        let mut rngs: Vec<ChaCha8Rng> = (0..3).map(|k| ChaCha8Rng::seed_from_u64(100 + k)).collect();
        let mut alone_rngs = rngs.clone();
        let mut runs: Vec<&mut Td3> = runs.iter_mut().collect();
        let mut pack = Td3Pack::new(&mut runs).unwrap();
        // Two critic steps an update and a delay of 2: an actor step every update.
        for update in 0..3 {
            let mut generators: Vec<&mut dyn rand::RngCore> = rngs.iter_mut().map(|r| r as &mut dyn rand::RngCore).collect();
            let packed = pack.update(&mut runs, &batch_lists, &mut generators);
            for (k, (single, figures)) in alone.iter_mut().zip(packed).enumerate() {
                let case = format!("run {k}, update {update}");
                let theirs = single.update(&batches[k], &QMax::default(), &mut alone_rngs[k]);
                assert_figures_close(&case, &figures, &theirs);
                assert_eq!(runs[k].critic_steps, single.critic_steps);
                assert_networks_close(&case, &*runs[k], single);
            }
        }
    }

    #[test]
    fn runs_with_other_delays_or_shapes_are_not_packed() {
        let _generator = crate::test_generator::hold();
        let make = |delay, hidden| Td3::new(Device::Cpu, ActorLayout::new(4, hidden, 2), &LearnerSection::default(), &Td3Config { policy_delay: delay, ..Default::default() });
        let pack = |mut runs: Vec<Td3>| Td3Pack::new(&mut runs.iter_mut().collect::<Vec<_>>()).err().map(|e| e.to_string());
        let e = pack(vec![make(2, 16), make(3, 16)]).unwrap();
        assert!(e.contains("td3.policy_delay"), "{e}");
        let e = pack(vec![make(2, 16), make(2, 32)]).unwrap();
        assert!(e.contains("network shape"), "{e}");
        let (mut a, mut b) = (make(2, 16), make(2, 16));
        b.critic_steps = 4;
        let e = Td3Pack::new(&mut [&mut a, &mut b]).err().unwrap().to_string();
        assert!(e.contains("critic steps"), "{e}");
    }
}
