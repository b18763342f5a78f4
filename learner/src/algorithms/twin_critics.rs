//! Clipped double Q (Fujimoto et al. 2018), shared by TD3 and SAC: two critics with their own
//! targets and optimizers, each fitted to the same targets y, the minimum of the two where a
//! value is read.

use super::{descend, mse};
use crate::adam::Adam;
use crate::backprop::{Pass, squared_error_gradients};
use crate::networks::{CriticNet, Mlp};
use crate::replay::Batch;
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
    pub fn new(rows: usize, critic: &CriticNet) -> Self {
        let pass = || Pass::new(rows, critic.mlp.sizes(), critic.mlp.device());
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

    /// One Adam step of critic `i` along the gradients in its gradient buffer (a pack's
    /// update writes them, see `td3::pack`).
    pub fn descend(&mut self, i: usize) {
        self.opts[i].step(&mut self.critics[i].mlp.flat);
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
