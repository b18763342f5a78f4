//! The paper's networks in tch (Section V): the actor mu(s) and the critic Q(s, a), each with
//! its own VarStore so that optimizers, target copies and soft updates address one network.
//!
//! Actor: Linear(obs, h) ReLU, Linear(h, h) Tanh, Linear(h, act) Tanh.
//! Critic: Linear(obs + act, h) ReLU, Linear(h, h) Tanh, Linear(h, 1).
//!
//! Every layer starts as `learner.init` says: PyTorch's `nn.Linear` default (weights and
//! biases U(+-1/sqrt(fan_in)), the paper's framework) or tch's (weights Kaiming-uniform with
//! the ReLU gain, U(+-sqrt(6/fan_in)); biases as PyTorch's).

use cocrit_protocol::{ActorLayout, NetworkInit};
use tch::nn::{self, Module};
use tch::{Device, Tensor};

/// The function after a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
    Identity,
}

impl Activation {
    fn apply(self, x: Tensor) -> Tensor {
        match self {
            Self::Relu => x.relu(),
            Self::Tanh => x.tanh(),
            Self::Identity => x,
        }
    }
}

/// The configuration of one linear layer of `fan_in` inputs under `init`.
fn linear_config(init: NetworkInit, fan_in: i64) -> nn::LinearConfig {
    let bound = 1.0 / (fan_in as f64).sqrt();
    let pytorch = nn::Init::Uniform { lo: -bound, up: bound };
    let ws_init = match init {
        NetworkInit::Pytorch => pytorch,
        NetworkInit::Kaiming => nn::init::DEFAULT_KAIMING_UNIFORM,
    };
    nn::LinearConfig { ws_init, bs_init: Some(pytorch), bias: true }
}

/// Three linear layers and the variables they live in.
#[derive(Debug)]
pub struct Mlp {
    pub vs: nn::VarStore,
    layers: [nn::Linear; 3],
    init: NetworkInit,
}

impl Mlp {
    fn new(device: Device, sizes: [i64; 4], init: NetworkInit) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let layer = |name: &str, k: usize| nn::linear(&root / name, sizes[k], sizes[k + 1], linear_config(init, sizes[k]));
        let layers = [layer("l1", 0), layer("l2", 1), layer("l3", 2)];
        Self { vs, layers, init }
    }

    /// The three layers' outputs after their activations (the last one is the network's output).
    pub fn layer_outputs(&self, x: &Tensor, activations: [Activation; 3]) -> [Tensor; 3] {
        let [l1, l2, l3] = &self.layers;
        let h1 = activations[0].apply(l1.forward(x));
        let h2 = activations[1].apply(l2.forward(&h1));
        let h3 = activations[2].apply(l3.forward(&h2));
        [h1, h2, h3]
    }

    pub fn layers(&self) -> &[nn::Linear; 3] {
        &self.layers
    }

    /// Parameters in the flat order of the protocol's layout: per layer weight, then bias.
    pub fn parameters(&self) -> Vec<&Tensor> {
        self.layers.iter().flat_map(|l| [&l.ws, l.bs.as_ref().expect("linear layers have biases")]).collect()
    }

    /// A network of the same shape with the same values (a target network).
    pub fn duplicate(&self, sizes: [i64; 4]) -> Self {
        let mut copy = Self::new(self.vs.device(), sizes, self.init);
        copy.vs.copy(&self.vs).expect("same shapes by construction");
        copy
    }

    /// Writes the variables to a safetensors file (names `l1.weight`, `l1.bias`, ...), readable
    /// by PyTorch users.
    pub fn save(&self, path: &std::path::Path) -> anyhow::Result<()> {
        self.vs.save(path).map_err(|e| anyhow::anyhow!("saving {}: {e}", path.display()))
    }

    /// Reads variables written by [`Self::save`] into a network of the same shape.
    pub fn load(&mut self, path: &std::path::Path) -> anyhow::Result<()> {
        self.vs.load(path).map_err(|e| anyhow::anyhow!("loading {}: {e}", path.display()))
    }

    /// theta_target <- tau theta + (1 - tau) theta_target, for every parameter.
    pub fn soft_update_from(&self, source: &Mlp, tau: f64) {
        tch::no_grad(|| {
            for (t, s) in self.parameters().into_iter().zip(source.parameters()) {
                let mut t = t.shallow_clone();
                let _ = t.lerp_(s, tau);
            }
        });
    }
}

/// The deterministic policy mu(s).
#[derive(Debug)]
pub struct ActorNet {
    pub mlp: Mlp,
    pub layout: ActorLayout,
}

impl ActorNet {
    pub fn new(device: Device, layout: ActorLayout, init: NetworkInit) -> Self {
        Self { mlp: Mlp::new(device, Self::sizes(layout), init), layout }
    }

    fn sizes(l: ActorLayout) -> [i64; 4] {
        [l.obs_dim as i64, l.hidden as i64, l.hidden as i64, l.act_dim as i64]
    }

    pub const ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Tanh];

    pub fn forward(&self, obs: &Tensor) -> Tensor {
        let [_, _, out] = self.layer_outputs(obs);
        out
    }

    /// Outputs of the three layers; the last is mu(obs).
    pub fn layer_outputs(&self, obs: &Tensor) -> [Tensor; 3] {
        self.mlp.layer_outputs(obs, Self::ACTIVATIONS)
    }

    pub fn duplicate(&self) -> Self {
        Self { mlp: self.mlp.duplicate(Self::sizes(self.layout)), layout: self.layout }
    }

    /// Writes every parameter, in the protocol's flat order, into `out`
    /// (length `layout.param_count()`).
    pub fn flatten_into(&self, out: &mut [f32]) {
        let mut offset = 0;
        for p in self.mlp.parameters() {
            let n = p.numel();
            let host = p.to_device(Device::Cpu).contiguous();
            host.copy_data(&mut out[offset..offset + n], n);
            offset += n;
        }
        assert_eq!(offset, out.len(), "flat buffer does not match the actor layout");
    }

    pub fn flatten(&self) -> Vec<f32> {
        let mut out = vec![0.0; self.layout.param_count()];
        self.flatten_into(&mut out);
        out
    }
}

/// The action-value function Q(s, a).
#[derive(Debug)]
pub struct CriticNet {
    pub mlp: Mlp,
    sizes: [i64; 4],
}

impl CriticNet {
    pub fn new(device: Device, obs_dim: usize, act_dim: usize, hidden: usize, init: NetworkInit) -> Self {
        let sizes = [(obs_dim + act_dim) as i64, hidden as i64, hidden as i64, 1];
        Self { mlp: Mlp::new(device, sizes, init), sizes }
    }

    pub const ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Identity];

    pub fn forward(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let [_, _, q] = self.layer_outputs(obs, action);
        q
    }

    /// Outputs of the three layers; the last is Q(obs, action).
    pub fn layer_outputs(&self, obs: &Tensor, action: &Tensor) -> [Tensor; 3] {
        self.mlp.layer_outputs(&Tensor::cat(&[obs, action], 1), Self::ACTIVATIONS)
    }

    pub fn duplicate(&self) -> Self {
        Self { mlp: self.mlp.duplicate(self.sizes), sizes: self.sizes }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_actors::policy::Policy;

    #[test]
    fn rust_forward_equals_tch_forward_on_random_inputs() {
        tch::manual_seed(3);
        for layout in [ActorLayout { obs_dim: 5, hidden: 256, act_dim: 1 }, ActorLayout { obs_dim: 28, hidden: 64, act_dim: 8 }] {
            let net = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
            let mut policy = Policy::new(layout);
            policy.load_params(&net.flatten());
            let obs = Tensor::randn([64, layout.obs_dim as i64], (tch::Kind::Float, Device::Cpu)) * 2.0;
            let expected = Vec::<f32>::try_from(net.forward(&obs).flatten(0, -1)).unwrap();
            let inputs = Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap();
            let mut action = vec![0.0; layout.act_dim];
            for (i, x) in inputs.chunks_exact(layout.obs_dim).enumerate() {
                policy.act(x, &mut action);
                for (k, (&a, &e)) in action.iter().zip(&expected[i * layout.act_dim..]).enumerate() {
                    assert!((a - e).abs() < 1e-5, "sample {i} dim {k}: rust {a} vs tch {e}");
                }
            }
        }
    }

    /// Bounds and variance of one layer's weights and biases: uniform in +-bound has
    /// variance bound^2 / 3.
    fn assert_uniform(values: &Tensor, bound: f64, what: &str) {
        let n = values.numel() as f64;
        let (lo, hi) = (values.min().double_value(&[]), values.max().double_value(&[]));
        assert!(lo >= -bound && hi <= bound, "{what}: [{lo}, {hi}] outside +-{bound}");
        if n >= 200.0 {
            assert!(hi > 0.9 * bound && lo < -0.9 * bound, "{what}: [{lo}, {hi}] does not fill +-{bound}");
        }
        let var = values.to_kind(tch::Kind::Double).square().mean(tch::Kind::Double).double_value(&[]);
        let expected = bound * bound / 3.0;
        // The variance of U^2 is (4/45) bound^4: five standard errors of the mean of n draws.
        let tolerance = 5.0 * (4.0 / 45.0f64).sqrt() * bound * bound / n.sqrt();
        assert!((var - expected).abs() < tolerance, "{what}: variance {var}, expected {expected} +- {tolerance}");
    }

    #[test]
    fn layers_start_as_pytorch_or_kaiming_says_with_their_bounds_and_variance() {
        tch::manual_seed(4);
        let layout = ActorLayout { obs_dim: 26, hidden: 256, act_dim: 6 };
        for init in [NetworkInit::Pytorch, NetworkInit::Kaiming] {
            let actor = ActorNet::new(Device::Cpu, layout, init);
            let critic = CriticNet::new(Device::Cpu, 26, 6, 256, init);
            for (net, mlp) in [("actor", &actor.mlp), ("critic", &critic.mlp)] {
                for (k, layer) in mlp.layers().iter().enumerate() {
                    let fan_in = layer.ws.size()[1] as f64;
                    let weight_bound = match init {
                        NetworkInit::Pytorch => 1.0 / fan_in.sqrt(),
                        NetworkInit::Kaiming => (6.0 / fan_in).sqrt(),
                    };
                    assert_uniform(&layer.ws, weight_bound, &format!("{init:?} {net} l{} weight", k + 1));
                    // A bias of one unit (the critic's output layer) has nothing to measure.
                    let bias = layer.bs.as_ref().unwrap();
                    if bias.numel() > 1 {
                        assert_uniform(bias, 1.0 / fan_in.sqrt(), &format!("{init:?} {net} l{} bias", k + 1));
                    } else {
                        assert!(bias.abs().double_value(&[0]) <= 1.0 / fan_in.sqrt());
                    }
                }
            }
        }
    }

    #[test]
    fn soft_update_is_the_convex_combination() {
        tch::manual_seed(0);
        let layout = ActorLayout { obs_dim: 3, hidden: 4, act_dim: 2 };
        let online = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let target = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let (a, b) = (online.flatten(), target.flatten());
        target.mlp.soft_update_from(&online.mlp, 0.1);
        let after = target.flatten();
        for ((x, y), z) in a.iter().zip(&b).zip(&after) {
            assert!((z - (0.1 * x + 0.9 * y)).abs() < 1e-6);
        }
        let copy = online.duplicate();
        assert_eq!(copy.flatten(), a);
    }
}
