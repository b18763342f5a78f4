//! Adam (Kingma and Ba) over one network's flat parameter buffer: on the CPU a step is one
//! vectorized pass over the parameters, their gradients and the two moments (seven libtorch
//! operations over the buffers took ~10 % of a DDPG run's learner, MKL's high-accuracy sqrt
//! among them), elsewhere seven element-wise operations over one tensor, into moment and
//! scratch buffers allocated once. Written out
//! rather than tch's optimizer so that its state (step count and the two moment estimates) can
//! be checkpointed and restored: tch keeps that state inside libtorch, out of reach. Same
//! update and defaults as PyTorch's `torch.optim.Adam` (betas 0.9/0.999, eps 1e-8, no weight
//! decay); a test pins it to tch's per-tensor Adam step for step.

use crate::flat::FlatParameters;
use crate::host_memory;
use tch::{Kind, Tensor};

/// Adam's state for one flat parameter buffer.
#[derive(Debug)]
pub struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken so far.
    pub step: u64,
    /// First and second moment estimates, in the parameters' flat layout.
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    /// Scratch: the squared gradient, then the step's denominator.
    scratch: Tensor,
    /// Values per parameter, to keep checkpoints per parameter.
    numels: Vec<usize>,
}

impl Adam {
    pub fn new(parameters: &FlatParameters, lr: f64) -> Self {
        let zeros = || parameters.values().zeros_like();
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, step: 0, exp_avg: zeros(), exp_avg_sq: zeros(), scratch: zeros(), numels: parameters.numels() }
    }

    /// Computes the gradients of `loss` with respect to `parameters` by autograd and takes one
    /// step (tests).
    #[cfg(test)]
    pub fn backward_step(&mut self, parameters: &mut FlatParameters, loss: &Tensor) {
        parameters.compute_gradients(loss);
        self.step(parameters);
    }

    /// One step with the gradients in `parameters`' gradient buffer:
    ///   m <- m + (1 - beta1) (g - m),  v <- v + (1 - beta2) (g^2 - v)
    ///   theta <- theta - lr / (1 - beta1^t) m / (sqrt(v) / sqrt(1 - beta2^t) + eps)
    pub fn step(&mut self, parameters: &mut FlatParameters) {
        self.step += 1;
        let t = self.step as i32;
        let step_size = self.lr / (1.0 - self.beta1.powi(t));
        let bias2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let buffers = [parameters.values(), parameters.gradients(), &self.exp_avg, &self.exp_avg_sq];
        if buffers.iter().all(|b| host_memory::has_host_values(b)) {
            let coefficients = Coefficients { m_weight: (1.0 - self.beta1) as f32, v_weight: (1.0 - self.beta2) as f32, step_size: step_size as f32, inverse_bias2_sqrt: (1.0 / bias2_sqrt) as f32, eps: self.eps as f32 };
            let (mut values, mut m, mut v) = (parameters.values().shallow_clone(), self.exp_avg.shallow_clone(), self.exp_avg_sq.shallow_clone());
            // SAFETY: four distinct buffers (the parameters, their gradients and the two moments),
            // touched by nothing else during the step.
            unsafe { fused_step(host_memory::values_mut(&mut values), host_memory::values(parameters.gradients()), host_memory::values_mut(&mut m), host_memory::values_mut(&mut v), coefficients) };
        } else {
            self.step_by_operations(parameters, step_size, bias2_sqrt);
        }
    }

    /// The step as seven libtorch operations over the buffers (a GPU's).
    fn step_by_operations(&mut self, parameters: &mut FlatParameters, step_size: f64, bias2_sqrt: f64) {
        let g = parameters.gradients();
        tch::no_grad(|| {
            let _ = self.exp_avg.lerp_(g, 1.0 - self.beta1);
            let _ = g.mul_out(&self.scratch, g);
            let _ = self.exp_avg_sq.lerp_(&self.scratch, 1.0 - self.beta2);
            // The denominator scaled by -1 / step_size, so that one addcdiv_ takes the step.
            let _ = self.exp_avg_sq.sqrt_out(&self.scratch);
            let _ = self.scratch.g_mul_scalar_(-1.0 / (bias2_sqrt * step_size));
            let _ = self.scratch.g_add_scalar_(-self.eps / step_size);
            let mut values = parameters.values().shallow_clone();
            let _ = values.addcdiv_(&self.exp_avg, &self.scratch);
        });
    }

    /// Replaces the state (restoring a checkpoint); one moment per parameter, each of that
    /// parameter's size.
    pub fn restore(&mut self, step: u64, exp_avg: &[Vec<f32>], exp_avg_sq: &[Vec<f32>]) -> anyhow::Result<()> {
        let n = self.numels.len();
        anyhow::ensure!(exp_avg.len() == n && exp_avg_sq.len() == n, "optimizer state has {} and {} moments for {n} parameters", exp_avg.len(), exp_avg_sq.len());
        for ((a, b), &numel) in exp_avg.iter().zip(exp_avg_sq).zip(&self.numels) {
            anyhow::ensure!(a.len() == numel && b.len() == numel, "optimizer moments of {} and {} values for a parameter of {numel}", a.len(), b.len());
        }
        let device = self.exp_avg.device();
        let flat = |moments: &[Vec<f32>]| Tensor::from_slice(&moments.concat()).to_device(device);
        tch::no_grad(|| {
            self.exp_avg.copy_(&flat(exp_avg));
            self.exp_avg_sq.copy_(&flat(exp_avg_sq));
        });
        self.step = step;
        Ok(())
    }

    /// The moments per parameter, in buffer order (for a checkpoint).
    pub fn moments(&self) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
        let split = |t: &Tensor| {
            let all = Vec::<f32>::try_from(t.to_kind(Kind::Float)).expect("a flat f32 tensor");
            let mut rest = all.as_slice();
            self.numels
                .iter()
                .map(|&n| {
                    let (head, tail) = rest.split_at(n);
                    rest = tail;
                    head.to_vec()
                })
                .collect()
        };
        (split(&self.exp_avg), split(&self.exp_avg_sq))
    }
}

/// A step's constants in f32, as libtorch's kernels take a scalar for an f32 tensor.
#[derive(Clone, Copy)]
struct Coefficients {
    m_weight: f32,
    v_weight: f32,
    step_size: f32,
    inverse_bias2_sqrt: f32,
    eps: f32,
}

/// m <- m + w1 (g - m), v <- v + w2 (g^2 - v), theta <- theta - step m / (sqrt(v) / sqrt(b2) + eps),
/// element by element (the moments' updates are `lerp_`'s formula for weights below 0.5).
fn fused_step(values: &mut [f32], gradients: &[f32], m: &mut [f32], v: &mut [f32], c: Coefficients) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { fused_step_avx2(values, gradients, m, v, c) };
    }
    fused_step_portable(values, gradients, m, v, c);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn fused_step_avx2(values: &mut [f32], gradients: &[f32], m: &mut [f32], v: &mut [f32], c: Coefficients) {
    fused_step_portable(values, gradients, m, v, c)
}

#[inline(always)]
fn fused_step_portable(values: &mut [f32], gradients: &[f32], m: &mut [f32], v: &mut [f32], c: Coefficients) {
    assert!(gradients.len() == values.len() && m.len() == values.len() && v.len() == values.len(), "Adam's buffers differ in length");
    for (((theta, &g), m), v) in values.iter_mut().zip(gradients).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m += c.m_weight * (g - *m);
        *v += c.v_weight * (g * g - *v);
        *theta -= c.step_size * *m / (v.sqrt() * c.inverse_bias2_sqrt + c.eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module, OptimizerConfig};
    use tch::Device;

    /// A three-layer MLP in its own store.
    fn mlp(vs: &nn::VarStore) -> nn::Sequential {
        let root = vs.root();
        nn::seq().add(nn::linear(&root / "l1", 4, 8, Default::default())).add_fn(|x| x.tanh()).add(nn::linear(&root / "l2", 8, 8, Default::default())).add_fn(|x| x.relu()).add(nn::linear(&root / "l3", 8, 2, Default::default()))
    }

    /// The store's variables in a fixed order (the flat layout of these tests).
    fn variables(vs: &nn::VarStore) -> Vec<Tensor> {
        let named = vs.variables();
        ["l1.weight", "l1.bias", "l2.weight", "l2.bias", "l3.weight", "l3.bias"].iter().map(|n| named[*n].shallow_clone()).collect()
    }

    #[test]
    fn adam_over_the_flat_buffer_equals_tchs_per_tensor_adam_step_for_step() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(0);
        let vs_flat = nn::VarStore::new(Device::Cpu);
        let net_flat = mlp(&vs_flat);
        let mut vs_ref = nn::VarStore::new(Device::Cpu);
        let net_ref = mlp(&vs_ref);
        vs_ref.copy(&vs_flat).unwrap();
        let mut flat = FlatParameters::adopt(variables(&vs_flat));
        let mut ours = Adam::new(&flat, 1e-2);
        let mut theirs = nn::Adam::default().build(&vs_ref, 1e-2).unwrap();
        let x = Tensor::randn([16, 4], (Kind::Float, Device::Cpu));
        for step in 1..=20 {
            ours.backward_step(&mut flat, &net_flat.forward(&x).square().mean(Kind::Float));
            theirs.backward_step(&net_ref.forward(&x).square().mean(Kind::Float));
            for (a, b) in variables(&vs_flat).iter().zip(variables(&vs_ref)) {
                let diff = (a - &b).abs().max().double_value(&[]);
                assert!(diff < 1e-6, "step {step}: {diff}");
            }
        }
        assert_eq!(ours.step, 20);
    }

    #[test]
    fn the_fused_cpu_step_equals_the_step_by_operations() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(2);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = mlp(&vs);
        let mut flat = FlatParameters::adopt(variables(&vs));
        let mut fused = Adam::new(&flat, 1e-2);
        let mut by_operations = Adam::new(&flat, 1e-2);
        let x = Tensor::randn([16, 4], (Kind::Float, Device::Cpu));
        for step in 1..=20 {
            flat.compute_gradients(&net.forward(&x).square().mean(Kind::Float));
            let start = flat.values().copy();
            fused.step(&mut flat);
            let after_fused = flat.values().copy();
            tch::no_grad(|| flat.values().shallow_clone().copy_(&start));
            by_operations.step += 1;
            let t = by_operations.step as i32;
            by_operations.step_by_operations(&mut flat, 1e-2 / (1.0 - 0.9f64.powi(t)), (1.0 - 0.999f64.powi(t)).sqrt());
            let diff = (&after_fused - flat.values()).abs().max().double_value(&[]);
            assert!(diff < 1e-7, "step {step}: parameters differ by {diff}");
            for (a, b) in [(&fused.exp_avg, &by_operations.exp_avg), (&fused.exp_avg_sq, &by_operations.exp_avg_sq)] {
                let moments = (a - b).abs().max().double_value(&[]) / b.abs().max().double_value(&[]);
                assert!(moments < 1e-6, "step {step}: moments differ by {moments} relative");
            }
        }
    }

    #[test]
    fn restoring_the_state_continues_identically() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(1);
        let (vs_a, vs_b) = (nn::VarStore::new(Device::Cpu), nn::VarStore::new(Device::Cpu));
        let (net_a, net_b) = (mlp(&vs_a), mlp(&vs_b));
        let mut a = FlatParameters::adopt(variables(&vs_a));
        let mut b = FlatParameters::adopt(variables(&vs_b));
        let mut opt_a = Adam::new(&a, 1e-2);
        let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu));
        for _ in 0..5 {
            opt_a.backward_step(&mut a, &net_a.forward(&x).sum(Kind::Float));
        }
        tch::no_grad(|| b.values().shallow_clone().copy_(a.values()));
        let mut opt_b = Adam::new(&b, 1e-2);
        let (m, v) = opt_a.moments();
        assert_eq!(m.iter().map(Vec::len).collect::<Vec<_>>(), a.numels(), "one moment per parameter");
        opt_b.restore(opt_a.step, &m, &v).unwrap();
        for _ in 0..5 {
            opt_a.backward_step(&mut a, &net_a.forward(&x).sum(Kind::Float));
            opt_b.backward_step(&mut b, &net_b.forward(&x).sum(Kind::Float));
        }
        assert_eq!(Vec::<f32>::try_from(a.values()).unwrap(), Vec::<f32>::try_from(b.values()).unwrap());
        let e = opt_b.restore(1, &m[..1], &v).unwrap_err().to_string();
        assert!(e.contains("1 and 6 moments for 6 parameters"), "{e}");
    }
}
