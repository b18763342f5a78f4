//! The paper's networks in tch (Section V): the actor mu(s) and the critic Q(s, a), each with
//! its own VarStore so that optimizers, target copies and soft updates address one network.
//!
//! Actor: Linear(obs, h) ReLU, Linear(h, h) Tanh, Linear(h, act) Tanh; SAC's squashed
//! Gaussian actor ends in Linear(h, 2 act) (mean and log std, see `cocrit_protocol::layout`);
//! the on-policy Gaussian actor (A2C, PPO) in Linear(h, act), the mean, beside a log std
//! variable of its own (`log_std`, one per action dimension, in the same flat buffer).
//! Value: Linear(obs, h) ReLU, Linear(h, h) Tanh, Linear(h, 1), V(s) of the on-policy methods.
//! Critic: Linear(obs + act, h) ReLU, Linear(h, h) Tanh, Linear(h, 1); D4PG's categorical
//! critic ends in Linear(h, atoms), the logits of a distribution of returns.
//!
//! Each network's parameters live in one flat buffer (`flat`): the layers' named variables
//! are views of it, so optimizer steps, soft updates and the actor's broadcast run over one
//! tensor while safetensors files keep per-layer names.
//!
//! Every layer starts as `learner.init` says: PyTorch's `nn.Linear` default (weights and
//! biases U(+-1/sqrt(fan_in)), the paper's framework) or tch's (weights Kaiming-uniform with
//! the ReLU gain, U(+-sqrt(6/fan_in)); biases as PyTorch's).

use crate::flat::FlatParameters;
use cocrit_protocol::{ActorLayout, NetworkInit, PolicyHead};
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

/// Three linear layers (and, for the on-policy Gaussian actor, a log std variable after them),
/// the variables they live in, and the flat buffer those are views of.
#[derive(Debug)]
pub struct Mlp {
    pub vs: nn::VarStore,
    layers: [nn::Linear; 3],
    init: NetworkInit,
    /// A state-independent log std over the outputs (`log_std`), the flat buffer's last entries.
    log_std: Option<Tensor>,
    pub flat: FlatParameters,
}

impl Mlp {
    fn new(device: Device, sizes: [i64; 4], init: NetworkInit) -> Self {
        Self::build(device, sizes, init, None)
    }

    /// Three layers and a log std variable of `sizes[3]` entries, each `initial`.
    fn with_log_std(device: Device, sizes: [i64; 4], init: NetworkInit, initial: f64) -> Self {
        Self::build(device, sizes, init, Some(initial))
    }

    fn build(device: Device, sizes: [i64; 4], init: NetworkInit, log_std: Option<f64>) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let layer = |name: &str, k: usize| nn::linear(&root / name, sizes[k], sizes[k + 1], linear_config(init, sizes[k]));
        let layers = [layer("l1", 0), layer("l2", 1), layer("l3", 2)];
        let log_std = log_std.map(|v| root.var("log_std", &[sizes[3]], nn::Init::Const(v)));
        let variables = layers.iter().flat_map(|l| [l.ws.shallow_clone(), l.bs.as_ref().expect("linear layers have biases").shallow_clone()]).chain(log_std.as_ref().map(Tensor::shallow_clone)).collect();
        let flat = FlatParameters::adopt(variables);
        Self { vs, layers, init, log_std, flat }
    }

    /// The three layers' outputs after their activations (the last one is the network's output).
    pub fn layer_outputs(&self, x: &Tensor, activations: [Activation; 3]) -> [Tensor; 3] {
        let [l1, l2, l3] = &self.layers;
        let h1 = activations[0].apply(l1.forward(x));
        let h2 = activations[1].apply(l2.forward(&h1));
        let h3 = activations[2].apply(l3.forward(&h2));
        [h1, h2, h3]
    }

    /// Inputs, the two hidden widths and outputs.
    pub fn sizes(&self) -> [i64; 4] {
        let [l1, l2, l3] = &self.layers;
        [l1.ws.size()[1], l1.ws.size()[0], l2.ws.size()[0], l3.ws.size()[0]]
    }

    pub fn layers(&self) -> &[nn::Linear; 3] {
        &self.layers
    }

    /// Parameters in the flat order of the protocol's layout: per layer weight, then bias.
    pub fn parameters(&self) -> &[Tensor] {
        self.flat.views()
    }

    /// A network of the same shape with the same values on `device` (a target network, or a
    /// snapshot for work off the update path).
    pub fn duplicate_on(&self, sizes: [i64; 4], device: Device) -> Self {
        let mut copy = Self::build(device, sizes, self.init, self.log_std.as_ref().map(|_| 0.0));
        tch::no_grad(|| copy.flat.copy_from(&self.flat));
        copy
    }

    /// Writes the variables to a safetensors file (names `l1.weight`, `l1.bias`, ...), readable
    /// by PyTorch users.
    pub fn save(&self, path: &std::path::Path) -> anyhow::Result<()> {
        self.vs.save(path).map_err(|e| anyhow::anyhow!("saving {}: {e}", path.display()))
    }

    /// Reads variables written by [`Self::save`] into a network of the same shape; a file of
    /// another shape is refused with the first variable that differs named, both shapes given.
    pub fn load(&mut self, path: &std::path::Path) -> anyhow::Result<()> {
        let mut saved = Tensor::read_safetensors(path).map_err(|e| anyhow::anyhow!("loading {}: {e}", path.display()))?;
        saved.sort_by(|a, b| a.0.cmp(&b.0));
        let ours = self.vs.variables();
        for (name, tensor) in &saved {
            match ours.get(name) {
                Some(var) if var.size() == tensor.size() => {}
                Some(var) => anyhow::bail!("{} holds {name} of shape {:?}, and this run's network has {:?}: it was written for other sizes (run.env, learner.hidden)", path.display(), tensor.size(), var.size()),
                None => anyhow::bail!("{} holds {name}, which this run's network lacks", path.display()),
            }
        }
        self.vs.load(path).map_err(|e| anyhow::anyhow!("loading {}: {e}", path.display()))
    }

    /// theta_target <- tau theta + (1 - tau) theta_target, for every parameter at once.
    pub fn soft_update_from(&mut self, source: &Mlp, tau: f64) {
        self.flat.lerp_towards(&source.flat, tau);
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The log std variable, where the network has one.
    pub fn log_std(&self) -> Option<&Tensor> {
        self.log_std.as_ref()
    }
}

/// The policy: deterministic mu(s), a squashed Gaussian, or a Gaussian with a
/// state-independent log std (the layout's head).
#[derive(Debug)]
pub struct ActorNet {
    pub mlp: Mlp,
    pub layout: ActorLayout,
}

impl ActorNet {
    /// A deterministic or squashed Gaussian actor (a Gaussian one's log std starts at 0).
    pub fn new(device: Device, layout: ActorLayout, init: NetworkInit) -> Self {
        Self::with_initial_log_std(device, layout, init, 0.0)
    }

    /// An actor whose log std, if its head has a state-independent one, starts at `log_std`.
    pub fn with_initial_log_std(device: Device, layout: ActorLayout, init: NetworkInit, log_std: f64) -> Self {
        let sizes = Self::sizes(layout);
        let mlp = match layout.head {
            PolicyHead::Gaussian => Mlp::with_log_std(device, sizes, init, log_std),
            PolicyHead::Deterministic | PolicyHead::SquashedGaussian => Mlp::new(device, sizes, init),
        };
        Self { mlp, layout }
    }

    fn sizes(l: ActorLayout) -> [i64; 4] {
        [l.obs_dim as i64, l.hidden as i64, l.hidden as i64, l.outputs() as i64]
    }

    /// The deterministic actor's activations.
    pub const ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Tanh];
    /// The squashed Gaussian's: its last layer is the Gaussian's parameters.
    pub const GAUSSIAN_ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Identity];

    /// The action without exploration: mu(obs), a squashed Gaussian's tanh(mean), or a
    /// Gaussian's mean clipped to [-1, 1].
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        let [_, _, out] = self.layer_outputs(obs);
        out
    }

    /// Outputs of the two hidden layers and the action of [`Self::forward`].
    pub fn layer_outputs(&self, obs: &Tensor) -> [Tensor; 3] {
        match self.layout.head {
            PolicyHead::Deterministic => self.mlp.layer_outputs(obs, Self::ACTIVATIONS),
            PolicyHead::SquashedGaussian => {
                let [h1, h2, out] = self.mlp.layer_outputs(obs, Self::GAUSSIAN_ACTIVATIONS);
                [h1, h2, out.narrow(1, 0, self.layout.act_dim as i64).tanh()]
            }
            PolicyHead::Gaussian => {
                let [h1, h2, mean] = self.mlp.layer_outputs(obs, Self::GAUSSIAN_ACTIVATIONS);
                [h1, h2, mean.clamp(-1.0, 1.0)]
            }
        }
    }

    /// A Gaussian's mean ([rows, act]) and its state-independent log std ([act]).
    pub fn mean_and_log_std(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let log_std = self.mlp.log_std().expect("only a Gaussian actor has a state-independent log std");
        let [_, _, mean] = self.mlp.layer_outputs(obs, Self::GAUSSIAN_ACTIVATIONS);
        (mean, log_std.shallow_clone())
    }

    /// A squashed Gaussian's mean and log standard deviation before any clamp ([rows, act] each).
    pub fn gaussian(&self, obs: &Tensor) -> (Tensor, Tensor) {
        assert_eq!(self.layout.head, PolicyHead::SquashedGaussian, "a deterministic actor has no Gaussian");
        let [_, _, out] = self.mlp.layer_outputs(obs, Self::GAUSSIAN_ACTIVATIONS);
        let act = self.layout.act_dim as i64;
        (out.narrow(1, 0, act), out.narrow(1, act, act))
    }

    pub fn duplicate(&self) -> Self {
        self.duplicate_on(self.device())
    }

    pub fn duplicate_on(&self, device: Device) -> Self {
        Self { mlp: self.mlp.duplicate_on(Self::sizes(self.layout), device), layout: self.layout }
    }

    pub fn device(&self) -> Device {
        self.mlp.device()
    }

    /// Every parameter in the protocol's flat order (`layout.param_count()` values), as the
    /// weights broadcast sends them: the flat buffer itself on the CPU, one copy from the
    /// device otherwise.
    pub fn broadcast_values(&mut self) -> &[f32] {
        self.mlp.flat.host_values()
    }

    /// A copy of [`Self::broadcast_values`].
    pub fn flatten(&self) -> Vec<f32> {
        Vec::<f32>::try_from(self.mlp.flat.values().to_device(Device::Cpu)).expect("a flat f32 buffer")
    }
}

/// The state-value function V(s) of the on-policy methods.
#[derive(Debug)]
pub struct ValueNet {
    pub mlp: Mlp,
}

impl ValueNet {
    pub fn new(device: Device, obs_dim: usize, hidden: usize, init: NetworkInit) -> Self {
        Self { mlp: Mlp::new(device, Self::sizes(obs_dim, hidden), init) }
    }

    fn sizes(obs_dim: usize, hidden: usize) -> [i64; 4] {
        [obs_dim as i64, hidden as i64, hidden as i64, 1]
    }

    pub const ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Identity];

    /// V(obs), [rows, 1].
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        let [_, _, v] = self.mlp.layer_outputs(obs, Self::ACTIVATIONS);
        v
    }

    pub fn duplicate_on(&self, device: Device) -> Self {
        let [obs_dim, hidden, _, _] = self.mlp.sizes();
        Self { mlp: self.mlp.duplicate_on(Self::sizes(obs_dim as usize, hidden as usize), device) }
    }
}

/// What the critic's last layer gives.
#[derive(Debug)]
pub enum CriticHead {
    /// Q(s, a) itself.
    Scalar,
    /// The logits of a categorical distribution of returns over the atoms `support` ([atoms]);
    /// Q(s, a) is its mean (D4PG).
    Categorical { support: Tensor },
}

/// The action-value function Q(s, a), or a distribution of returns whose mean it is.
#[derive(Debug)]
pub struct CriticNet {
    pub mlp: Mlp,
    sizes: [i64; 4],
    head: CriticHead,
}

impl CriticNet {
    pub fn new(device: Device, obs_dim: usize, act_dim: usize, hidden: usize, init: NetworkInit) -> Self {
        let sizes = [(obs_dim + act_dim) as i64, hidden as i64, hidden as i64, 1];
        Self { mlp: Mlp::new(device, sizes, init), sizes, head: CriticHead::Scalar }
    }

    /// A categorical critic over `atoms` atoms evenly spaced on [v_min, v_max].
    pub fn categorical(device: Device, obs_dim: usize, act_dim: usize, hidden: usize, init: NetworkInit, atoms: usize, (v_min, v_max): (f64, f64)) -> Self {
        let sizes = [(obs_dim + act_dim) as i64, hidden as i64, hidden as i64, atoms as i64];
        let support = Tensor::linspace(v_min, v_max, atoms as i64, (tch::Kind::Float, device));
        Self { mlp: Mlp::new(device, sizes, init), sizes, head: CriticHead::Categorical { support } }
    }

    pub const ACTIVATIONS: [Activation; 3] = [Activation::Relu, Activation::Tanh, Activation::Identity];

    /// Q(obs, action), [rows, 1]: the output, or the categorical distribution's mean.
    pub fn forward(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let [_, _, q] = self.layer_outputs(obs, action);
        q
    }

    /// Outputs of the two hidden layers and Q(obs, action).
    pub fn layer_outputs(&self, obs: &Tensor, action: &Tensor) -> [Tensor; 3] {
        let [h1, h2, out] = self.mlp.layer_outputs(&Tensor::cat(&[obs, action], 1), Self::ACTIVATIONS);
        let q = match &self.head {
            CriticHead::Scalar => out,
            CriticHead::Categorical { support } => out.softmax(1, tch::Kind::Float).matmul(&support.unsqueeze(1)),
        };
        [h1, h2, q]
    }

    /// The last layer's outputs: Q for a scalar critic, the atoms' logits for a categorical one.
    pub fn logits(&self, obs: &Tensor, action: &Tensor) -> Tensor {
        let [_, _, out] = self.mlp.layer_outputs(&Tensor::cat(&[obs, action], 1), Self::ACTIVATIONS);
        out
    }

    /// The atoms of a categorical critic.
    pub fn support(&self) -> Option<&Tensor> {
        match &self.head {
            CriticHead::Scalar => None,
            CriticHead::Categorical { support } => Some(support),
        }
    }

    pub fn duplicate(&self) -> Self {
        self.duplicate_on(self.mlp.device())
    }

    pub fn duplicate_on(&self, device: Device) -> Self {
        let head = match &self.head {
            CriticHead::Scalar => CriticHead::Scalar,
            CriticHead::Categorical { support } => CriticHead::Categorical { support: support.to_device(device) },
        };
        Self { mlp: self.mlp.duplicate_on(self.sizes, device), sizes: self.sizes, head }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_actors::policy::Policy;

    #[test]
    fn rust_forward_equals_tch_forward_on_random_inputs() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(3);
        for layout in [ActorLayout::new(5, 256, 1), ActorLayout::new(28, 64, 8)] {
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

    #[test]
    fn the_squashed_gaussians_rust_forward_equals_tchs_mean_action_and_sample() {
        let _generator = crate::test_generator::hold();
        use rand::SeedableRng;
        use rand_distr::Distribution;
        tch::manual_seed(5);
        let layout = ActorLayout::new(7, 64, 3).with_head(PolicyHead::SquashedGaussian);
        let net = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let mut policy = Policy::new(layout).with_log_std_range(-20.0, 2.0);
        policy.load_params(&net.flatten());
        let obs = Tensor::randn([32, 7], (tch::Kind::Float, Device::Cpu)) * 2.0;
        let inputs = Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap();
        let mean_action = Vec::<f32>::try_from(net.forward(&obs).flatten(0, -1)).unwrap();
        let (mean, log_std) = net.gaussian(&obs);
        let (mean, std) = (Vec::<f32>::try_from(mean.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(log_std.clamp(-20.0, 2.0).exp().flatten(0, -1)).unwrap());
        let mut action = [0.0; 3];
        for (i, x) in inputs.chunks_exact(7).enumerate() {
            policy.act(x, &mut action);
            for k in 0..3 {
                assert!((action[k] - mean_action[3 * i + k]).abs() < 1e-5, "row {i} dim {k}: the mean action");
            }
            // The same normal draws by hand: tanh(mean + std eps).
            let seed = 100 + i as u64;
            policy.sample(x, &mut action, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for k in 0..3 {
                let eps: f32 = rand_distr::StandardNormal.sample(&mut rng);
                let expected = (mean[3 * i + k] + std[3 * i + k] * eps).tanh();
                assert!((action[k] - expected).abs() < 1e-5, "row {i} dim {k}: a sample");
            }
        }
    }

    #[test]
    fn the_gaussians_rust_forward_equals_tchs_mean_log_density_and_value() {
        let _generator = crate::test_generator::hold();
        use rand::SeedableRng;
        tch::manual_seed(6);
        let layout = ActorLayout::new(7, 64, 3).with_head(PolicyHead::Gaussian);
        let actor = ActorNet::with_initial_log_std(Device::Cpu, layout, NetworkInit::Pytorch, -0.5);
        let value = ValueNet::new(Device::Cpu, 7, 64, NetworkInit::Pytorch);
        // The broadcast: the actor's buffer (layers, then log std), then the value network's.
        let mut params = actor.flatten();
        assert_eq!(params.len(), layout.policy_param_count() + layout.log_std_len());
        assert!(params[layout.policy_param_count()..].iter().all(|&v| v == -0.5), "log std starts where asked");
        params.extend(Vec::<f32>::try_from(value.mlp.flat.values()).unwrap());
        assert_eq!(params.len(), layout.param_count());
        let mut policy = Policy::new(layout);
        policy.load_params(&params);
        let obs = Tensor::randn([32, 7], (tch::Kind::Float, Device::Cpu)) * 2.0;
        let inputs = Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap();
        let mean_action = Vec::<f32>::try_from(actor.forward(&obs).flatten(0, -1)).unwrap();
        let values = Vec::<f32>::try_from(value.forward(&obs).flatten(0, -1)).unwrap();
        let (mean, log_std) = actor.mean_and_log_std(&obs);
        let mut action = [0.0; 3];
        for (i, x) in inputs.chunks_exact(7).enumerate() {
            policy.act(x, &mut action);
            for k in 0..3 {
                assert!((action[k] - mean_action[3 * i + k]).abs() < 1e-5, "row {i} dim {k}: the mean action");
            }
            assert!((policy.value(x) - values[i]).abs() < 1e-5, "row {i}: V(s)");
            // The sample's log-density by tch's formula at the action the Rust policy drew.
            let log_prob = policy.sample_gaussian(x, &mut action, &mut rand_chacha::ChaCha8Rng::seed_from_u64(i as u64));
            let a = Tensor::from_slice(&action).view([1, 3]);
            let expected = crate::algorithms::gaussian::log_prob(&mean.narrow(0, i as i64, 1), &log_std, &a).double_value(&[0, 0]);
            assert!((f64::from(log_prob) - expected).abs() < 1e-4, "row {i}: log pi rust {log_prob} vs tch {expected}");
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
        let _generator = crate::test_generator::hold();
        tch::manual_seed(4);
        let layout = ActorLayout::new(26, 256, 6);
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

    /// Each named variable's values, in the protocol's order, read through the store.
    fn per_layer_values(mlp: &Mlp) -> Vec<Vec<f32>> {
        let named = mlp.vs.variables();
        ["l1.weight", "l1.bias", "l2.weight", "l2.bias", "l3.weight", "l3.bias"].iter().map(|n| Vec::<f32>::try_from(named[*n].flatten(0, -1)).unwrap()).collect()
    }

    #[test]
    fn one_soft_update_equals_the_per_layer_formula() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(0);
        let layout = ActorLayout::new(3, 4, 2);
        let online = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let mut target = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let (a, b) = (per_layer_values(&online.mlp), per_layer_values(&target.mlp));
        target.mlp.soft_update_from(&online.mlp, 0.1);
        for ((x, y), z) in a.iter().zip(&b).zip(per_layer_values(&target.mlp)) {
            for ((x, y), z) in x.iter().zip(y).zip(z) {
                assert!((z - (0.1 * x + 0.9 * y)).abs() < 1e-6);
            }
        }
        let copy = online.duplicate();
        assert_eq!(per_layer_values(&copy.mlp), a);
    }

    #[test]
    fn the_broadcast_buffer_is_the_actors_parameters_in_the_layout_hashs_order() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(8);
        let layout = ActorLayout::new(5, 16, 2);
        let mut actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        // The layout hash names the order: per layer the row-major [out, in] weight, then the bias.
        let expected: Vec<f32> = per_layer_values(&actor.mlp).concat();
        let [l1, _, _] = actor.mlp.layers();
        assert_eq!(l1.ws.size(), vec![16, 5], "[out, in]");
        assert_eq!(&expected[..5], &Vec::<f32>::try_from(l1.ws.get(0)).unwrap()[..], "row-major: the first row first");
        assert_eq!(actor.broadcast_values().len(), layout.param_count());
        assert_eq!(actor.broadcast_values(), expected.as_slice());
        // The buffer is the parameters, not a copy: an optimizer step shows in the next read.
        let _ = tch::no_grad(|| actor.mlp.flat.values().shallow_clone().g_add_scalar_(1.0));
        assert_eq!(actor.broadcast_values()[0], expected[0] + 1.0);
    }

    #[test]
    fn safetensors_files_keep_per_layer_names_and_load_into_the_flat_buffer() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(9);
        let dir = std::env::temp_dir().join(format!("cocrit-networks-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("critic.safetensors");
        let critic = CriticNet::new(Device::Cpu, 4, 2, 8, NetworkInit::Pytorch);
        critic.mlp.save(&path).unwrap();
        let mut names: Vec<(String, Vec<i64>)> = Tensor::read_safetensors(&path).unwrap().into_iter().map(|(n, t)| (n, t.size())).collect();
        names.sort();
        let expected = [("l1.bias", vec![8]), ("l1.weight", vec![8, 6]), ("l2.bias", vec![8]), ("l2.weight", vec![8, 8]), ("l3.bias", vec![1]), ("l3.weight", vec![1, 8])];
        assert_eq!(names, expected.map(|(n, s)| (n.to_string(), s)).to_vec(), "the layers' names and shapes, nothing else");

        let mut other = CriticNet::new(Device::Cpu, 4, 2, 8, NetworkInit::Pytorch);
        other.mlp.load(&path).unwrap();
        assert_eq!(Vec::<f32>::try_from(other.mlp.flat.values()).unwrap(), Vec::<f32>::try_from(critic.mlp.flat.values()).unwrap(), "loaded through the views");
        let (obs, act) = (Tensor::randn([3, 4], (tch::Kind::Float, Device::Cpu)), Tensor::randn([3, 2], (tch::Kind::Float, Device::Cpu)));
        assert_eq!(Vec::<f32>::try_from(other.forward(&obs, &act).flatten(0, -1)).unwrap(), Vec::<f32>::try_from(critic.forward(&obs, &act).flatten(0, -1)).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
