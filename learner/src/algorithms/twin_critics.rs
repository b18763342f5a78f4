//! Clipped double Q (Fujimoto et al. 2018), shared by TD3 and SAC: two critics with their own
//! targets and optimizers, each fitted to the same targets y, the minimum of the two where a
//! value is read. [`TwinStacks`] are the twins of K runs of a pack (`td3::pack`, `sac::pack`),
//! stacked (`stacked`).

use super::{descend, mse};
use crate::adam::Adam;
use crate::backprop::{Layers, Pass, squared_error_gradients};
use crate::networks::{CriticNet, Mlp};
use crate::replay::Batch;
use crate::stacked::Stack;
use cocrit_protocol::ActorLayout;
use cocrit_protocol::config::LearnerSection;
use tch::{Device, Kind, Tensor};

/// The buffers of the twin critics' written-out passes (`backprop`) for batches of one size:
/// the targets' at (s', a') and the critics' at (s, a), each pair on its first pass's
/// assembled input.
pub struct TwinPasses {
    targets: [Pass; 2],
    critics: [Pass; 2],
}

impl TwinPasses {
    /// Through one run's critics, or (`TwinStacks`) each of K stacked ones.
    pub fn new(rows: usize, critic: &impl Layers) -> Self {
        let pass = || Pass::for_layers(rows, critic);
        Self { targets: [pass(), pass()], critics: [pass(), pass()] }
    }
}

/// Two critics, their targets and optimizers.
pub struct TwinCritics {
    pub critics: [CriticNet; 2],
    pub targets: [CriticNet; 2],
    opts: [Adam; 2],
}

impl TwinCritics {
    pub fn new(device: Device, layout: ActorLayout, config: &LearnerSection) -> Self {
        let critic = || CriticNet::new(device, layout.obs_dim, layout.act_dim, layout.hidden, config.init);
        let critics = [critic(), critic()];
        Self {
            targets: [critics[0].duplicate(), critics[1].duplicate()],
            opts: [Adam::new(&critics[0].mlp.flat, config.critic_lr), Adam::new(&critics[1].mlp.flat, config.critic_lr)],
            critics,
        }
    }

    /// min(Q1, Q2) at (obs, action), with gradients where the inputs have them.
    pub fn min(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let [q1, q2] = &self.critics;
        q1.forward(obs, action).minimum(&q2.forward(obs, action))
    }

    /// min(Q1', Q2') of the targets at (obs, action).
    pub fn target_min(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let [q1, q2] = &self.targets;
        q1.forward(obs, action).minimum(&q2.forward(obs, action))
    }

    /// One Adam step of each critic on mean (y - Qi(s, a))^2; returns the first critic's loss
    /// and mean Q.
    pub fn step(&mut self, batch: &Batch, y: &Tensor) -> (Tensor, Tensor) {
        let mut first = None;
        for (critic, opt) in self.critics.iter_mut().zip(&mut self.opts) {
            let q = critic.forward(&batch.obs, &batch.action);
            let loss = mse(&q, y);
            descend(&mut critic.mlp, opt, &loss);
            first.get_or_insert((loss.detach(), q.detach().mean(Kind::Float)));
        }
        first.expect("two critics")
    }

    /// [`Self::target_min`] through written-out passes (no autograd: call under `no_grad`).
    pub fn target_min_through(&self, passes: &TwinPasses, obs: &Tensor, action: &Tensor) -> Tensor {
        let x = passes.targets[0].assemble_input(&[obs, action]);
        let [q1, q2] = [0, 1].map(|i| passes.targets[i].forward(&self.targets[i].mlp, CriticNet::ACTIVATIONS, x));
        q1.minimum(q2)
    }

    /// [`Self::step`] with the gradients of written-out passes (no autograd: call under
    /// `no_grad`).
    pub fn step_through(&mut self, passes: &TwinPasses, batch: &Batch, y: &Tensor) -> (Tensor, Tensor) {
        let x = passes.critics[0].assemble_input(&[&batch.obs, &batch.action]);
        let mut first = None;
        for ((critic, opt), pass) in self.critics.iter_mut().zip(&mut self.opts).zip(&passes.critics) {
            let figures = squared_error_gradients(pass, &critic.mlp, x, y);
            opt.step(&mut critic.mlp.flat);
            first.get_or_insert(figures);
        }
        first.expect("two critics")
    }


    /// theta_i' <- tau theta_i + (1 - tau) theta_i' for both.
    pub fn soft_update(&mut self, tau: f64) {
        tch::no_grad(|| {
            for (target, critic) in self.targets.iter_mut().zip(&self.critics) {
                target.mlp.soft_update_from(&critic.mlp, tau);
            }
        });
    }

    /// The four networks by name: `critic`, `critic_target` (the first critic's, read by the
    /// probe and the tools as any run's), `critic2`, `critic2_target`.
    pub fn networks(&self) -> [(&'static str, &Mlp); 4] {
        let ([c1, c2], [t1, t2]) = (&self.critics, &self.targets);
        [("critic", &c1.mlp), ("critic_target", &t1.mlp), ("critic2", &c2.mlp), ("critic2_target", &t2.mlp)]
    }

    pub fn networks_mut(&mut self) -> [(&'static str, &mut Mlp); 4] {
        let ([c1, c2], [t1, t2]) = (&mut self.critics, &mut self.targets);
        [("critic", &mut c1.mlp), ("critic_target", &mut t1.mlp), ("critic2", &mut c2.mlp), ("critic2_target", &mut t2.mlp)]
    }

    pub fn optimizers(&self) -> [(&'static str, &Adam); 2] {
        let [o1, o2] = &self.opts;
        [("critic", o1), ("critic2", o2)]
    }

    pub fn optimizers_mut(&mut self) -> [(&'static str, &mut Adam); 2] {
        let [o1, o2] = &mut self.opts;
        [("critic", o1), ("critic2", o2)]
    }
}

/// The twin critics and targets of a pack's K runs, each network moved into the rows of one
/// stack (`stacked`); each run keeps its `TwinCritics` (its optimizers, and its networks as
/// rows of these).
pub struct TwinStacks {
    critics: [Stack; 2],
    targets: [Stack; 2],
}

impl TwinStacks {
    /// Stacks the runs' twins, in this order (one network shape).
    pub fn adopt(runs: &mut [&mut TwinCritics]) -> Self {
        let mut stack = |pick: fn(&mut TwinCritics) -> &mut Mlp| Stack::adopt(&mut runs.iter_mut().map(|r| pick(r)).collect::<Vec<_>>());
        let critics = [stack(|r| &mut r.critics[0].mlp), stack(|r| &mut r.critics[1].mlp)];
        let targets = [stack(|r| &mut r.targets[0].mlp), stack(|r| &mut r.targets[1].mlp)];
        Self { critics, targets }
    }

    /// The first critic's stack (the passes' shapes; a deterministic actor's step through it).
    pub fn first_critic(&self) -> &Stack {
        &self.critics[0]
    }

    pub fn critic(&self, i: usize) -> &Stack {
        &self.critics[i]
    }

    /// Whether run `k`'s four networks are row k of the stacks.
    pub fn holds(&self, k: usize, twins: &TwinCritics) -> bool {
        let row_of = |stack: &Stack, net: &Mlp| stack.values().get(k as i64).data_ptr() == net.flat.values().data_ptr();
        (0..2).all(|i| row_of(&self.critics[i], &twins.critics[i].mlp) && row_of(&self.targets[i], &twins.targets[i].mlp))
    }

    /// Each run's min(Q1', Q2') at ([K, rows, obs], [K, rows, act]), under `no_grad`.
    pub fn target_min(&self, passes: &TwinPasses, obs: &Tensor, action: &Tensor) -> Tensor {
        let x = passes.targets[0].assemble_input(&[obs, action]);
        let [q1, q2] = [0, 1].map(|i| passes.targets[i].forward(&self.targets[i], CriticNet::ACTIVATIONS, x));
        q1.minimum(q2)
    }

    /// One Adam step of each run's two critics on mean (y - Qi(s, a))^2, run k's `y` row k
    /// ([K, rows, 1]), under `no_grad`; `runs` are the pack's twins in its order. Returns each
    /// run's first critic loss and mean Q, [K] each.
    pub fn step(&self, passes: &TwinPasses, obs: &Tensor, action: &Tensor, y: &Tensor, runs: &mut [&mut TwinCritics]) -> (Tensor, Tensor) {
        let x = passes.critics[0].assemble_input(&[obs, action]);
        let mut first = None;
        for (i, pass) in passes.critics.iter().enumerate() {
            let figures = squared_error_gradients(pass, &self.critics[i], x, y);
            for run in runs.iter_mut() {
                run.opts[i].step(&mut run.critics[i].mlp.flat);
            }
            first.get_or_insert(figures);
        }
        first.expect("two critics")
    }
}
