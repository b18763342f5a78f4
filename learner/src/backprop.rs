//! The networks' forward and backward passes written out for the update: every layer's
//! output and the gradients flowing back through it go into buffers allocated once, with
//! out= operations and no autograd graph (the per-operation book-keeping that an eager
//! update spends most of its non-matmul time on). Tests pin every gradient to autograd's.
//!
//! For a layer z = x W^T + b, h = f(z), given g = dL/dh:
//!   dL/dz = g f'(z)      ReLU: g [h > 0];  tanh: g (1 - h^2);  identity: g
//!   dL/dW = (dL/dz)^T x,   dL/db = sum over rows of dL/dz,   dL/dx = (dL/dz) W
//!
//! A pass runs through one network ([rows, cols] buffers, matrix products) or through K stacked
//! networks at once (`stacked`: [K, rows, cols] buffers, the same products batched over the K
//! runs), whichever [`Layers`] it is given.

use crate::networks::{Activation, ActorNet, CriticNet, Mlp};
use tch::{Device, Kind, Tensor};

/// The layers a pass runs through, with the buffers their parameter gradients go to: one
/// network's ([out, in] weights, [out] biases) or K stacked networks' ([K, out, in] weights,
/// [K, 1, out] biases and [K, out] bias gradients).
pub trait Layers {
    /// Layer k's weight and bias.
    fn layer(&self, k: usize) -> (&Tensor, &Tensor);
    /// Where layer k's weight and bias gradients go.
    fn layer_gradients(&self, k: usize) -> (&Tensor, &Tensor);
    /// Inputs, the two hidden widths and outputs.
    fn sizes(&self) -> [i64; 4];
    /// The networks stacked (None: one network).
    fn runs(&self) -> Option<usize>;
    fn device(&self) -> Device;
}

impl Layers for Mlp {
    fn layer(&self, k: usize) -> (&Tensor, &Tensor) {
        let p = self.flat.value_views();
        (&p[2 * k], &p[2 * k + 1])
    }

    fn layer_gradients(&self, k: usize) -> (&Tensor, &Tensor) {
        let g = self.flat.gradient_views();
        (&g[2 * k], &g[2 * k + 1])
    }

    fn sizes(&self) -> [i64; 4] {
        Mlp::sizes(self)
    }

    fn runs(&self) -> Option<usize> {
        None
    }

    fn device(&self) -> Device {
        Mlp::device(self)
    }
}

/// out = a b, batched over the leading dimension where the operands have one.
fn product_out(out: &Tensor, a: &Tensor, b: &Tensor) {
    let _ = if a.dim() == 3 { a.bmm_out(out, b) } else { a.mm_out(out, b) };
}

/// The last two dimensions swapped (a matrix's transpose, or each stacked one's).
fn transposed(t: &Tensor) -> Tensor {
    t.transpose(-2, -1)
}

/// The buffers of one pass of `rows` inputs through one network, or through each of K stacked
/// ones.
#[derive(Debug)]
pub struct Pass {
    /// The network's input where it is assembled from parts (the critic's [obs, action]).
    input: Tensor,
    /// Each layer's output after its activation; the last is the network's output.
    outputs: [Tensor; 3],
    /// dL/dz of each layer (an identity layer's is its dL/dh, and its buffer goes unused).
    pre_activation_grads: [Tensor; 3],
    /// dL/dh of the two hidden layers.
    hidden_grads: [Tensor; 2],
    /// dL/dx.
    input_grad: Tensor,
}

/// What a backward pass computes besides the pre-activation gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wanted {
    /// dL/d parameters, into the network's gradient buffer.
    ParameterGradients,
    /// dL/dx only (a loss that runs through this network to another's parameters); the
    /// network's gradient buffer is left as it was.
    InputGradient,
}

impl Pass {
    /// Buffers for `rows` inputs through a network of layer sizes `sizes` (inputs, hidden,
    /// hidden, outputs).
    pub fn new(rows: usize, sizes: [i64; 4], device: Device) -> Self {
        Self::with_leading(&[rows as i64], sizes, device)
    }

    /// Buffers for `rows` inputs per network through `runs` stacked networks.
    pub fn stacked(runs: usize, rows: usize, sizes: [i64; 4], device: Device) -> Self {
        Self::with_leading(&[runs as i64, rows as i64], sizes, device)
    }

    /// Buffers for the layers of `net`, `rows` inputs per network.
    pub fn for_layers(rows: usize, net: &impl Layers) -> Self {
        match net.runs() {
            None => Self::new(rows, net.sizes(), net.device()),
            Some(runs) => Self::stacked(runs, rows, net.sizes(), net.device()),
        }
    }

    /// Buffers of shape [leading.., cols].
    fn with_leading(leading: &[i64], sizes: [i64; 4], device: Device) -> Self {
        let buffer = |cols: i64| Tensor::zeros([leading, &[cols]].concat(), (Kind::Float, device));
        Self {
            input: buffer(sizes[0]),
            outputs: [buffer(sizes[1]), buffer(sizes[2]), buffer(sizes[3])],
            pre_activation_grads: [buffer(sizes[1]), buffer(sizes[2]), buffer(sizes[3])],
            hidden_grads: [buffer(sizes[1]), buffer(sizes[2])],
            input_grad: buffer(sizes[0]),
        }
    }

    /// Rows per network.
    pub fn rows(&self) -> usize {
        self.input.size()[self.input.dim() - 2] as usize
    }

    /// Writes the parts side by side (along their last dimension) into the input buffer and
    /// returns it.
    pub fn assemble_input(&self, parts: &[&Tensor]) -> &Tensor {
        let _ = Tensor::cat_out(&self.input, parts, self.input.dim() as i64 - 1);
        &self.input
    }

    /// The network's output of the latest forward pass.
    pub fn output(&self) -> &Tensor {
        &self.outputs[2]
    }

    /// dL/dx of the latest [`Wanted::InputGradient`] backward pass.
    pub fn input_grad(&self) -> &Tensor {
        &self.input_grad
    }

    /// Runs `x` ([rows, inputs], or [K, rows, inputs] through K stacked networks) through
    /// `net`; returns the output buffer.
    pub fn forward(&self, net: &impl Layers, activations: [Activation; 3], x: &Tensor) -> &Tensor {
        let mut input = x;
        for (k, activation) in activations.into_iter().enumerate() {
            let out = &self.outputs[k];
            let (weight, bias) = net.layer(k);
            let _ = if weight.dim() == 3 { bias.baddbmm_out(out, input, &transposed(weight)) } else { bias.addmm_out(out, input, &weight.tr()) };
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

    /// Propagates `output_grad` = dL/d output back through the latest forward pass of `net`
    /// on `x`, computing what `wanted` says (K stacked networks: the sum of their losses, each
    /// of its own network).
    pub fn backward(&self, net: &impl Layers, activations: [Activation; 3], x: &Tensor, output_grad: &Tensor, wanted: Wanted) {
        let rows_dim = self.input.dim() as i64 - 2;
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
                let (weight_grad, bias_grad) = net.layer_gradients(k);
                product_out(weight_grad, &transposed(grad_z), input);
                let _ = grad_z.sum_intlist_out(bias_grad, [rows_dim].as_slice(), false, Kind::Float);
            }
            if k > 0 {
                product_out(&self.hidden_grads[k - 1], grad_z, net.layer(k).0);
                grad_h = &self.hidden_grads[k - 1];
            } else if wanted == Wanted::InputGradient {
                product_out(&self.input_grad, grad_z, net.layer(0).0);
            }
        }
    }
}

/// The passes of a deterministic actor's step through a critic, L_mu = -mean Q(s, mu(s)), for
/// batches of one size: mu(s), Q(s, mu(s)) and the closed-form dL/dQ = -1 / rows. Through K
/// stacked actors and critics, each run's step through its own critic.
#[derive(Debug)]
pub struct ActorStepPasses {
    /// mu(s): its forward pass may serve other uses before the step (the energies of DDPG-COS).
    pub actor: Pass,
    critic: Pass,
    q_grad: Tensor,
}

impl ActorStepPasses {
    pub fn new(rows: usize, actor: &impl Layers, critic: &impl Layers) -> Self {
        let (actor, critic) = (Pass::for_layers(rows, actor), Pass::for_layers(rows, critic));
        let q_grad = critic.output().full_like(-1.0 / rows as f64);
        Self { actor, critic, q_grad }
    }

    pub fn rows(&self) -> usize {
        self.actor.rows()
    }

    /// mu(s) of `obs` into the actor pass.
    pub fn forward_actor(&self, actor: &impl Layers, obs: &Tensor) -> &Tensor {
        self.actor.forward(actor, ActorNet::ACTIVATIONS, obs)
    }

    /// L_mu = -mean Q(s, mu(s)) through `critic` as it stands (K stacked critics: each run's,
    /// [K]), with the actor's parameter gradients written into its gradient buffer (the
    /// critic's are not computed). Reads mu(s) from the latest [`Self::forward_actor`], which
    /// must have been on `obs`.
    pub fn actor_gradients(&self, actor: &impl Layers, critic: &impl Layers, obs: &Tensor) -> Tensor {
        let mu = self.actor.output();
        let x = self.critic.assemble_input(&[obs, mu]);
        let q = self.critic.forward(critic, CriticNet::ACTIVATIONS, x);
        let actor_loss = -per_run_mean(q);
        self.critic.backward(critic, CriticNet::ACTIVATIONS, x, &self.q_grad, Wanted::InputGradient);
        let last = obs.dim() as i64 - 1;
        let (obs_dim, act_dim) = (obs.size()[last as usize], mu.size()[last as usize]);
        let mu_grad = self.critic.input_grad().narrow(last, obs_dim, act_dim);
        self.actor.backward(actor, ActorNet::ACTIVATIONS, obs, &mu_grad, Wanted::ParameterGradients);
        actor_loss
    }
}

/// One critic's gradient of L_Q = mean (y - Q(x))^2 through `pass` on its assembled input `x`
/// (dL/dQ = 2 (Q - y) / rows), written into its gradient buffer; returns the loss and mean Q
/// (K stacked critics: each run's, [K] each).
pub fn squared_error_gradients(pass: &Pass, critic: &impl Layers, x: &Tensor, y: &Tensor) -> (Tensor, Tensor) {
    let q = pass.forward(critic, CriticNet::ACTIVATIONS, x);
    let error = q - y;
    let q_grad = &error * (2.0 / pass.rows() as f64);
    pass.backward(critic, CriticNet::ACTIVATIONS, x, &q_grad, Wanted::ParameterGradients);
    (per_run_mean(&error.square()), per_run_mean(q))
}

/// The mean of a pass's [rows, cols] output, or each run's of a stacked [K, rows, cols] one ([K]).
pub fn per_run_mean(t: &Tensor) -> Tensor {
    if t.dim() == 3 { t.mean_dim([1i64, 2].as_slice(), false, Kind::Float) } else { t.mean(Kind::Float) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::networks::{ActorNet, CriticNet};
    use cocrit_protocol::{ActorLayout, NetworkInit};

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// A loss that weighs every output differently: L = sum(c * out), dL/d out = c.
    fn weights_like(out: &Tensor) -> Tensor {
        Tensor::randn(out.size().as_slice(), (Kind::Float, Device::Cpu))
    }

    #[test]
    fn outputs_and_every_gradient_equal_autograds_for_the_actor_and_the_critic() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(21);
        let layout = ActorLayout::new(5, 24, 3);
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let mut critic = CriticNet::new(Device::Cpu, 5, 3, 24, NetworkInit::Pytorch);
        let rows = 17;
        let obs = Tensor::randn([rows, 5], (Kind::Float, Device::Cpu)) * 2.0;
        let action = Tensor::rand([rows, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;

        // The actor: outputs and parameter gradients.
        let pass = Pass::new(rows as usize, [5, 24, 24, 3], Device::Cpu);
        let out = tch::no_grad(|| pass.forward(&actor.mlp, ActorNet::ACTIVATIONS, &obs).copy());
        let reference = actor.forward(&obs);
        assert!(max_abs_diff(&out, &reference) < 1e-6);
        let c = weights_like(&out);
        tch::no_grad(|| pass.backward(&actor.mlp, ActorNet::ACTIVATIONS, &obs, &c, Wanted::ParameterGradients));
        let ours = actor.mlp.flat.gradients().copy();
        let mut actor = actor;
        actor.mlp.flat.compute_gradients(&(&reference * &c).sum(Kind::Float));
        assert!(max_abs_diff(&ours, actor.mlp.flat.gradients()) < 1e-5, "actor parameter gradients");

        // The critic: parameter gradients, then the input gradient alone.
        let pass = Pass::new(rows as usize, [8, 24, 24, 1], Device::Cpu);
        let x = pass.assemble_input(&[&obs, &action]).copy();
        assert!(x.equal(&Tensor::cat(&[&obs, &action], 1)));
        let q = tch::no_grad(|| pass.forward(&critic.mlp, CriticNet::ACTIVATIONS, &x).copy());
        let action_leaf = action.copy().set_requires_grad(true);
        let reference = critic.forward(&obs, &action_leaf);
        assert!(max_abs_diff(&q, &reference) < 1e-6);
        let c = weights_like(&q);
        tch::no_grad(|| pass.backward(&critic.mlp, CriticNet::ACTIVATIONS, &x, &c, Wanted::ParameterGradients));
        let ours = critic.mlp.flat.gradients().copy();
        critic.mlp.flat.compute_gradients(&(&reference * &c).sum(Kind::Float));
        assert!(max_abs_diff(&ours, critic.mlp.flat.gradients()) < 1e-5, "critic parameter gradients");

        let before = critic.mlp.flat.gradients().copy();
        tch::no_grad(|| pass.backward(&critic.mlp, CriticNet::ACTIVATIONS, &x, &c, Wanted::InputGradient));
        assert!(critic.mlp.flat.gradients().equal(&before), "an input-gradient pass leaves the parameter gradients alone");
        let reference = critic.forward(&obs, &action_leaf);
        let expected = Tensor::run_backward(&[(&reference * &c).sum(Kind::Float)], &[&action_leaf], false, false).remove(0);
        assert!(max_abs_diff(&pass.input_grad().narrow(1, 5, 3), &expected) < 1e-5, "dL/d action");
    }

    #[test]
    fn relu_units_that_are_off_pass_no_gradient() {
        let _generator = crate::test_generator::hold();
        // One unit per layer, ReLU everywhere, and a negative pre-activation in layer 1.
        let layout = ActorLayout::new(1, 1, 1);
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        tch::no_grad(|| {
            actor.mlp.flat.values().shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, -1.0, 1.0, 0.0, 1.0, 0.0]));
        });
        let pass = Pass::new(2, [1, 1, 1, 1], Device::Cpu);
        let relu = [Activation::Relu; 3];
        let x = Tensor::from_slice(&[0.5f32, 3.0]).view([2, 1]);
        // z1 = x - 1: off for 0.5, on (2) for 3; the output is relu(relu(z1)) = [0, 2].
        let out = tch::no_grad(|| pass.forward(&actor.mlp, relu, &x).copy());
        assert_eq!(Vec::<f32>::try_from(out.flatten(0, -1)).unwrap(), vec![0.0, 2.0]);
        let g = Tensor::ones([2, 1], (Kind::Float, Device::Cpu));
        tch::no_grad(|| pass.backward(&actor.mlp, relu, &x, &g, Wanted::ParameterGradients));
        // dL/dW1 = sum over rows that are on of x: 3; dL/db1 = 1 (the row at 0.5 passes none).
        let grads = Vec::<f32>::try_from(actor.mlp.flat.gradients()).unwrap();
        assert_eq!(&grads[..2], &[3.0, 1.0]);
    }
}
