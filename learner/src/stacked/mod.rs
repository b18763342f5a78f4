//! Networks of one shape, one per run of a pack (several runs trained by one learner, see
//! `algorithms::ddpg::pack`), in one [K, P] buffer: row k is run k's flat parameter buffer
//! (its `FlatParameters` are moved into it, so its optimizer, soft updates, weights broadcast
//! and checkpoints work on it as on a network alone), and each layer's weights of the K runs
//! are one [K, out, in] view of it, the layers `backprop`'s passes run through with batched
//! matrix products. The gradients likewise; and the K runs' minibatches, stacked.

use crate::backprop::Layers;
use crate::networks::Mlp;
use crate::replay::Batch;
use tch::{Device, Kind, Tensor};

/// The values or gradients of one layer of the K networks: weights [K, out, in], biases.
#[derive(Debug)]
pub struct LayerViews {
    pub weight: Tensor,
    /// Biases as [K, 1, out] for the values (they broadcast over a batch's rows), [K, out] for
    /// the gradients (a sum over rows writes them).
    pub bias: Tensor,
}

/// Each run's value of one setting as a [K, 1, 1] tensor on `device`, to broadcast over the
/// runs' stacked [K, rows, cols] batches.
pub fn per_run<R>(runs: &[&mut R], device: Device, value: impl Fn(&R) -> f64) -> Tensor {
    Tensor::from_slice(&runs.iter().map(|r| value(r) as f32).collect::<Vec<_>>()).view([-1, 1, 1]).to_device(device)
}

/// K networks of one shape in one buffer of values and one of gradients.
#[derive(Debug)]
pub struct Stack {
    /// [K, P]: row k is run k's network.
    values: Tensor,
    gradients: Tensor,
    layers: [LayerViews; 3],
    layer_gradients: [LayerViews; 3],
    sizes: [i64; 4],
}

impl Stack {
    /// Moves the networks (one shape, three layers, no log std) into the rows of one buffer, in
    /// this order; their values are kept.
    pub fn adopt(networks: &mut [&mut Mlp]) -> Self {
        let first = networks.first().expect("at least one network to stack");
        let (sizes, len, device) = (first.sizes(), first.flat.len(), first.device());
        for net in networks.iter() {
            assert!(net.sizes() == sizes && net.log_std().is_none(), "stacked networks share one shape and have no log std: {:?} and {sizes:?}", net.sizes());
        }
        let runs = networks.len() as i64;
        let values = Tensor::zeros([runs, len as i64], (Kind::Float, device));
        let gradients = values.zeros_like();
        for (k, net) in networks.iter_mut().enumerate() {
            net.flat.move_into(values.get(k as i64), gradients.get(k as i64));
        }
        let views = |buffer: &Tensor, bias_rows: bool| {
            let mut offset = 0;
            [0, 1, 2].map(|l| {
                let (inputs, outputs) = (sizes[l], sizes[l + 1]);
                let weight = buffer.narrow(1, offset, outputs * inputs).view([runs, outputs, inputs]);
                offset += outputs * inputs;
                let bias = buffer.narrow(1, offset, outputs);
                offset += outputs;
                LayerViews { weight, bias: if bias_rows { bias.view([runs, 1, outputs]) } else { bias } }
            })
        };
        Self { layers: views(&values, true), layer_gradients: views(&gradients, false), values, gradients, sizes }
    }

    /// Networks in the stack.
    pub fn runs(&self) -> usize {
        self.values.size()[0] as usize
    }

    /// [K, P]: every network's values, row k run k's.
    pub fn values(&self) -> &Tensor {
        &self.values
    }

    /// [K, P], in the layout of [`Self::values`].
    pub fn gradients(&self) -> &Tensor {
        &self.gradients
    }

    pub fn layers(&self) -> &[LayerViews; 3] {
        &self.layers
    }
}

impl Layers for Stack {
    fn layer(&self, k: usize) -> (&Tensor, &Tensor) {
        (&self.layers[k].weight, &self.layers[k].bias)
    }

    fn layer_gradients(&self, k: usize) -> (&Tensor, &Tensor) {
        (&self.layer_gradients[k].weight, &self.layer_gradients[k].bias)
    }

    fn sizes(&self) -> [i64; 4] {
        self.sizes
    }

    fn runs(&self) -> Option<usize> {
        Some(Stack::runs(self))
    }

    fn device(&self) -> Device {
        self.values.device()
    }
}

/// The K runs' batches of one critic step, stacked: [K, rows, cols] per field.
pub struct StackedBatch {
    pub obs: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub terminated: Tensor,
    pub next_obs: Tensor,
    /// [obs; next_obs] per run, [K, 2 rows, obs] (the compatible critic's target-actor pass).
    pub states: Tensor,
}

impl StackedBatch {
    pub fn new(runs: usize, rows: usize, obs_dim: i64, act_dim: i64, device: Device) -> Self {
        let buffer = |rows: usize, cols: i64| Tensor::zeros([runs as i64, rows as i64, cols], (Kind::Float, device));
        Self { obs: buffer(rows, obs_dim), action: buffer(rows, act_dim), reward: buffer(rows, 1), terminated: buffer(rows, 1), next_obs: buffer(rows, obs_dim), states: buffer(2 * rows, obs_dim) }
    }

    /// The critic steps and rows of an update's batches (`batches[k]`: run k's, one per critic
    /// step): every run the same number of steps, every batch one size.
    pub fn shape_of(batches: &[&[Batch]]) -> (usize, usize) {
        let steps = batches[0].len();
        assert!(steps > 0 && batches.iter().all(|b| b.len() == steps), "every run of the pack takes the same number of critic steps");
        let rows = batches[0][0].size();
        assert!(batches.iter().flat_map(|b| b.iter()).all(|b| b.size() == rows), "every batch of an update has one size");
        (steps, rows)
    }

    /// Copies run k's batch into row k of every field (`states` only `with_states`).
    pub fn fill(&self, batches: &[&Batch], with_states: bool) {
        let stack = |out: &Tensor, field: fn(&Batch) -> &Tensor| {
            let _ = Tensor::stack_out(out, &batches.iter().map(|b| field(b)).collect::<Vec<_>>(), 0);
        };
        stack(&self.obs, |b| &b.obs);
        stack(&self.action, |b| &b.action);
        stack(&self.reward, |b| &b.reward);
        stack(&self.terminated, |b| &b.terminated);
        stack(&self.next_obs, |b| &b.next_obs);
        if with_states {
            stack(&self.states, |b| &b.states);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backprop::{ActorStepPasses, Pass, Wanted};
    use crate::networks::{ActorNet, CriticNet};
    use cocrit_protocol::{ActorLayout, NetworkInit};

    #[test]
    fn each_row_is_its_network_and_each_layer_view_its_weights() {
        let _generator = crate::test_generator::hold();
        let layout = ActorLayout::new(3, 8, 2);
        let mut nets: Vec<ActorNet> = (0..3).map(|_| ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch)).collect();
        let before: Vec<Vec<f32>> = nets.iter().map(ActorNet::flatten).collect();
        let obs = Tensor::randn([4, 3], (Kind::Float, Device::Cpu));
        let outputs: Vec<Tensor> = nets.iter().map(|n| tch::no_grad(|| n.forward(&obs))).collect();
        let stack = Stack::adopt(&mut nets.iter_mut().map(|n| &mut n.mlp).collect::<Vec<_>>());
        assert_eq!((stack.runs(), Layers::sizes(&stack)), (3, [3, 8, 8, 2]));
        for (k, net) in nets.iter_mut().enumerate() {
            assert_eq!(net.flatten(), before[k], "run {k} keeps its values");
            assert_eq!(net.broadcast_values(), before[k].as_slice(), "and broadcasts them from its row");
            assert!(tch::no_grad(|| net.forward(&obs)).equal(&outputs[k]), "run {k} computes as before");
            assert!(stack.layers()[1].weight.get(k as i64).equal(&net.mlp.layers()[1].ws), "layer 2's weights of run {k}");
            assert!(stack.layers()[2].bias.get(k as i64).get(0).equal(net.mlp.layers()[2].bs.as_ref().unwrap()));
        }
        // A write into a run's gradient buffer is the stack's row, at the layer's place.
        let _ = nets[1].mlp.flat.gradient_views()[2].shallow_clone().fill_(4.0);
        let layer_2 = stack.layer_gradients(1).0;
        assert_eq!(layer_2.sum(Kind::Float).double_value(&[]), 4.0 * 64.0);
        assert!(layer_2.get(1).eq(4.0).all().int64_value(&[]) == 1);
        // And a write into the stack is the run's.
        let _ = tch::no_grad(|| stack.values().get(2).fill_(0.5));
        assert!(nets[2].flatten().iter().all(|&v| v == 0.5) && nets[0].flatten() == before[0]);
    }

    fn close(ours: &Tensor, theirs: &Tensor, what: &str) {
        let scale = theirs.abs().max().double_value(&[]).max(1e-12);
        let diff = (ours - theirs).abs().max().double_value(&[]);
        assert!(diff <= 1e-5 * scale, "{what}: {diff} against a scale of {scale}");
    }

    #[test]
    fn every_pass_through_the_stack_equals_k_single_passes() {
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
        let pass = Pass::for_layers(rows as usize, &critic_stack);
        let steps = ActorStepPasses::new(rows as usize, &actor_stack, &critic_stack);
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
