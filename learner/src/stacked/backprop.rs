//! `backprop`'s passes for K stacked networks at once: the same layers and gradients, each
//! matrix product a batched one over the K runs ([K, rows, in] inputs, [K, out, in] weights),
//! so that K runs' update costs the operations of one. Buffers allocated once, out=
//! operations, no autograd; a test pins every output and gradient to K passes of `backprop`.

use super::Stack;
use crate::backprop::Wanted;
use crate::networks::{Activation, ActorNet, CriticNet};
use tch::{Device, Kind, Tensor};

/// The buffers of one pass of `rows` inputs per run through K stacked networks.
#[derive(Debug)]
pub struct StackedPass {
    /// The networks' input where it is assembled from parts, [K, rows, inputs].
    input: Tensor,
    /// Each layer's output after its activation, [K, rows, width]; the last is the output.
    outputs: [Tensor; 3],
    /// dL/dz of each layer (an identity layer's is its dL/dh, and its buffer goes unused).
    pre_activation_grads: [Tensor; 3],
    /// dL/dh of the two hidden layers.
    hidden_grads: [Tensor; 2],
    /// dL/dx.
    input_grad: Tensor,
}

impl StackedPass {
    /// Buffers for `rows` inputs per run through `runs` networks of layer sizes `sizes`.
    pub fn new(runs: usize, rows: usize, sizes: [i64; 4], device: Device) -> Self {
        let buffer = |cols: i64| Tensor::zeros([runs as i64, rows as i64, cols], (Kind::Float, device));
        Self {
            input: buffer(sizes[0]),
            outputs: [buffer(sizes[1]), buffer(sizes[2]), buffer(sizes[3])],
            pre_activation_grads: [buffer(sizes[1]), buffer(sizes[2]), buffer(sizes[3])],
            hidden_grads: [buffer(sizes[1]), buffer(sizes[2])],
            input_grad: buffer(sizes[0]),
        }
    }

    /// Rows per run.
    pub fn rows(&self) -> usize {
        self.input.size()[1] as usize
    }

    /// Writes the parts ([K, rows, cols] each) side by side into the input buffer.
    pub fn assemble_input(&self, parts: &[&Tensor]) -> &Tensor {
        let _ = Tensor::cat_out(&self.input, parts, 2);
        &self.input
    }

    /// The networks' output of the latest forward pass, [K, rows, outputs].
    pub fn output(&self) -> &Tensor {
        &self.outputs[2]
    }

    /// dL/dx of the latest [`Wanted::InputGradient`] backward pass.
    pub fn input_grad(&self) -> &Tensor {
        &self.input_grad
    }

    /// Runs `x` ([K, rows, inputs]) through the stacked networks; returns the output buffer.
    pub fn forward(&self, stack: &Stack, activations: [Activation; 3], x: &Tensor) -> &Tensor {
        let mut input = x;
        for (k, (activation, layer)) in activations.into_iter().zip(stack.layers()).enumerate() {
            let out = &self.outputs[k];
            let _ = layer.bias.baddbmm_out(out, input, &layer.weight.transpose(1, 2));
            let mut out = out.shallow_clone();
            match activation {
                Activation::Relu => drop(out.relu_()),
                Activation::Tanh => crate::tanh::tanh_(&mut out),
                Activation::Identity => {}
            }
            input = &self.outputs[k];
        }
        self.output()
    }

    /// Propagates `output_grad` = dL/d output ([K, rows, outputs]; the sum of the K runs'
    /// losses, each of its own network) back through the latest forward pass on `x`, computing
    /// what `wanted` says.
    pub fn backward(&self, stack: &Stack, activations: [Activation; 3], x: &Tensor, output_grad: &Tensor, wanted: Wanted) {
        let (layers, grads) = (stack.layers(), stack.layer_gradients());
        let mut grad_h = output_grad;
        for k in (0..3).rev() {
            let buffer = &self.pre_activation_grads[k];
            let grad_z = match activations[k] {
                Activation::Relu => {
                    let _ = self.outputs[k].threshold_backward_grad_input(buffer, grad_h, 0.0);
                    buffer
                }
                Activation::Tanh => {
                    let _ = Tensor::tanh_backward_grad_input(buffer, grad_h, &self.outputs[k]);
                    buffer
                }
                Activation::Identity => grad_h,
            };
            let input = if k == 0 { x } else { &self.outputs[k - 1] };
            if wanted == Wanted::ParameterGradients {
                let _ = grad_z.transpose(1, 2).bmm_out(&grads[k].weight, input);
                let _ = grad_z.sum_intlist_out(&grads[k].bias, [1i64].as_slice(), false, Kind::Float);
            }
            if k > 0 {
                let _ = grad_z.bmm_out(&self.hidden_grads[k - 1], &layers[k].weight);
                grad_h = &self.hidden_grads[k - 1];
            } else if wanted == Wanted::InputGradient {
                let _ = grad_z.bmm_out(&self.input_grad, &layers[0].weight);
            }
        }
    }
}

/// The passes of K deterministic actors' steps through their critics, L_mu = -mean Q(s, mu(s))
/// per run, for batches of one size: mu(s), Q(s, mu(s)) and dL/dQ = -1 / rows.
#[derive(Debug)]
pub struct StackedActorStep {
    /// mu(s): its forward pass may serve other uses before the step (the energies of DDPG-COS).
    pub actor: StackedPass,
    critic: StackedPass,
    q_grad: Tensor,
}

impl StackedActorStep {
    pub fn new(rows: usize, actor: &Stack, critic: &Stack, device: Device) -> Self {
        let runs = actor.runs();
        Self {
            actor: StackedPass::new(runs, rows, actor.sizes(), device),
            critic: StackedPass::new(runs, rows, critic.sizes(), device),
            q_grad: Tensor::full([runs as i64, rows as i64, 1], -1.0 / rows as f64, (Kind::Float, device)),
        }
    }

    /// mu(s) of `obs` ([K, rows, obs]) into the actor pass.
    pub fn forward_actor(&self, actor: &Stack, obs: &Tensor) -> &Tensor {
        self.actor.forward(actor, ActorNet::ACTIVATIONS, obs)
    }

    /// Each run's L_mu through its critic as it stands, [K], with the actors' parameter
    /// gradients written into their gradient buffers (the critics' are not computed). Reads
    /// mu(s) from the latest [`Self::forward_actor`], which must have been on `obs`.
    pub fn actor_gradients(&self, actor: &Stack, critic: &Stack, obs: &Tensor) -> Tensor {
        let mu = self.actor.output();
        let x = self.critic.assemble_input(&[obs, mu]);
        let q = self.critic.forward(critic, CriticNet::ACTIVATIONS, x);
        let actor_loss = -q.mean_dim([1i64, 2].as_slice(), false, Kind::Float);
        self.critic.backward(critic, CriticNet::ACTIVATIONS, x, &self.q_grad, Wanted::InputGradient);
        let (obs_dim, act_dim) = (obs.size()[2], mu.size()[2]);
        let mu_grad = self.critic.input_grad().narrow(2, obs_dim, act_dim);
        self.actor.backward(actor, ActorNet::ACTIVATIONS, obs, &mu_grad, Wanted::ParameterGradients);
        actor_loss
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backprop::{ActorStepPasses, Pass};
    use cocrit_protocol::{ActorLayout, NetworkInit};

    fn close(ours: &Tensor, theirs: &Tensor, what: &str) {
        let scale = theirs.abs().max().double_value(&[]).max(1e-12);
        let diff = (ours - theirs).abs().max().double_value(&[]);
        assert!(diff <= 1e-5 * scale, "{what}: {diff} against a scale of {scale}");
    }

    #[test]
    fn every_output_and_gradient_equals_k_single_passes() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(31);
        let (runs, rows) = (3usize, 19i64);
        let layout = ActorLayout::new(5, 24, 3);
        let mut actors: Vec<ActorNet> = (0..runs).map(|_| ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch)).collect();
        let mut critics: Vec<CriticNet> = (0..runs).map(|_| CriticNet::new(Device::Cpu, 5, 3, 24, NetworkInit::Pytorch)).collect();
        let obs = Tensor::randn([runs as i64, rows, 5], (Kind::Float, Device::Cpu));
        let action = Tensor::rand([runs as i64, rows, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let c = Tensor::randn([runs as i64, rows, 1], (Kind::Float, Device::Cpu));

        // One at a time first, with `backprop`'s passes.
        let single: Vec<_> = (0..runs)
            .map(|k| {
                let (obs, action, c) = (obs.get(k as i64), action.get(k as i64), c.get(k as i64));
                let pass = Pass::new(rows as usize, critics[k].mlp.sizes(), Device::Cpu);
                tch::no_grad(|| {
                    let x = pass.assemble_input(&[&obs, &action]).copy();
                    let q = pass.forward(&critics[k].mlp, CriticNet::ACTIVATIONS, &x).copy();
                    pass.backward(&critics[k].mlp, CriticNet::ACTIVATIONS, &x, &c, Wanted::ParameterGradients);
                    let steps = ActorStepPasses::new(rows as usize, &actors[k].mlp, &critics[k].mlp);
                    let mu = steps.forward_actor(&actors[k].mlp, &obs).copy();
                    let loss = steps.actor_gradients(&actors[k].mlp, &critics[k].mlp, &obs);
                    (q, mu, loss, critics[k].mlp.flat.gradients().copy(), actors[k].mlp.flat.gradients().copy())
                })
            })
            .collect();

        let actor_stack = Stack::adopt(&mut actors.iter_mut().map(|n| &mut n.mlp).collect::<Vec<_>>());
        let critic_stack = Stack::adopt(&mut critics.iter_mut().map(|n| &mut n.mlp).collect::<Vec<_>>());
        let _ = tch::no_grad(|| actor_stack.gradients().shallow_clone().fill_(0.0));
        let _ = tch::no_grad(|| critic_stack.gradients().shallow_clone().fill_(0.0));
        let pass = StackedPass::new(runs, rows as usize, critic_stack.sizes(), Device::Cpu);
        let steps = StackedActorStep::new(rows as usize, &actor_stack, &critic_stack, Device::Cpu);
        let (q, mu, loss) = tch::no_grad(|| {
            let x = pass.assemble_input(&[&obs, &action]).copy();
            let q = pass.forward(&critic_stack, CriticNet::ACTIVATIONS, &x).copy();
            pass.backward(&critic_stack, CriticNet::ACTIVATIONS, &x, &c, Wanted::ParameterGradients);
            let mu = steps.forward_actor(&actor_stack, &obs).copy();
            (q, mu, steps.actor_gradients(&actor_stack, &critic_stack, &obs))
        });
        for (k, (q_k, mu_k, loss_k, critic_grad, actor_grad)) in single.iter().enumerate() {
            let run = k as i64;
            close(&q.get(run), q_k, &format!("run {k}: Q"));
            close(&mu.get(run), mu_k, &format!("run {k}: mu"));
            close(&loss.get(run), loss_k, &format!("run {k}: actor loss"));
            close(critics[k].mlp.flat.gradients(), critic_grad, &format!("run {k}: critic gradients"));
            close(actors[k].mlp.flat.gradients(), actor_grad, &format!("run {k}: actor gradients"));
        }
    }
}
