//! Adam (Kingma and Ba), written out over tch tensors so that its state (step count and the
//! two moment estimates of every parameter) can be checkpointed and restored: tch's own
//! optimizer keeps that state inside libtorch, out of reach. Same update and defaults as
//! PyTorch's `torch.optim.Adam` (betas 0.9/0.999, eps 1e-8, no weight decay); a test pins it
//! to tch's Adam.

use tch::{Kind, Tensor};

/// Adam over a fixed list of parameters.
#[derive(Debug)]
pub struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    params: Vec<Tensor>,
    /// Steps taken so far.
    pub step: u64,
    /// First and second moment estimates, one per parameter.
    pub exp_avg: Vec<Tensor>,
    pub exp_avg_sq: Vec<Tensor>,
}

impl Adam {
    pub fn new(params: Vec<Tensor>, lr: f64) -> Self {
        let zeros = |ps: &[Tensor]| ps.iter().map(|p| tch::no_grad(|| p.zeros_like())).collect();
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, exp_avg: zeros(&params), exp_avg_sq: zeros(&params), params, step: 0 }
    }

    /// Zeroes the gradients, backpropagates `loss`, and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) {
        for p in &mut self.params {
            p.zero_grad();
        }
        loss.backward();
        self.step_once();
    }

    fn step_once(&mut self) {
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2 = 1.0 - self.beta2.powi(t);
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter_mut().zip(&mut self.exp_avg).zip(&mut self.exp_avg_sq) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.g_mul_scalar_(self.beta1).g_add_(&(&g * (1.0 - self.beta1)));
                let _ = v.g_mul_scalar_(self.beta2).g_add_(&(&g * &g * (1.0 - self.beta2)));
                let denom = v.sqrt() / bias2.sqrt() + self.eps;
                let _ = p.g_sub_(&(&*m / denom * (self.lr / bias1)));
            }
        });
    }

    /// Replaces the state (restoring a checkpoint); shapes must match the parameters.
    pub fn restore(&mut self, step: u64, exp_avg: &[Vec<f32>], exp_avg_sq: &[Vec<f32>]) -> anyhow::Result<()> {
        anyhow::ensure!(exp_avg.len() == self.params.len() && exp_avg_sq.len() == self.params.len(), "optimizer state has {} moments for {} parameters", exp_avg.len(), self.params.len());
        for ((m, v), (a, b)) in self.exp_avg.iter_mut().zip(&mut self.exp_avg_sq).zip(exp_avg.iter().zip(exp_avg_sq)) {
            anyhow::ensure!(a.len() == m.numel() && b.len() == v.numel(), "optimizer moment of {} values for a parameter of {}", a.len(), m.numel());
            let shape = m.size();
            tch::no_grad(|| {
                m.copy_(&Tensor::from_slice(a).view(shape.as_slice()));
                v.copy_(&Tensor::from_slice(b).view(shape.as_slice()));
            });
        }
        self.step = step;
        Ok(())
    }

    /// The moments as flat vectors (for a checkpoint).
    pub fn moments(&self) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
        let flat = |ts: &[Tensor]| ts.iter().map(|t| Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)).expect("f32 tensor")).collect();
        (flat(&self.exp_avg), flat(&self.exp_avg_sq))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, Module, OptimizerConfig};
    use tch::Device;

    #[test]
    fn matches_tchs_adam_step_for_step() {
        tch::manual_seed(0);
        let vs_a = nn::VarStore::new(Device::Cpu);
        let net_a = nn::linear(vs_a.root() / "l", 4, 3, Default::default());
        let mut vs_b = nn::VarStore::new(Device::Cpu);
        let net_b = nn::linear(vs_b.root() / "l", 4, 3, Default::default());
        vs_b.copy(&vs_a).unwrap();
        let mut ours = Adam::new(vec![net_a.ws.shallow_clone(), net_a.bs.as_ref().unwrap().shallow_clone()], 1e-2);
        let mut theirs = nn::Adam::default().build(&vs_b, 1e-2).unwrap();
        let x = Tensor::randn([16, 4], (Kind::Float, Device::Cpu));
        for _ in 0..20 {
            ours.backward_step(&net_a.forward(&x).square().mean(Kind::Float));
            theirs.backward_step(&net_b.forward(&x).square().mean(Kind::Float));
        }
        let diff = (&net_a.ws - &net_b.ws).abs().max().double_value(&[]);
        assert!(diff < 1e-6, "{diff}");
        assert_eq!(ours.step, 20);
    }

    #[test]
    fn restoring_the_state_continues_identically() {
        tch::manual_seed(1);
        let make = || {
            let vs = nn::VarStore::new(Device::Cpu);
            let lin = nn::linear(vs.root() / "l", 3, 2, Default::default());
            (vs, lin)
        };
        let (vs_a, a) = make();
        let (mut vs_b, b) = make();
        vs_b.copy(&vs_a).unwrap();
        let params = |l: &nn::Linear| vec![l.ws.shallow_clone(), l.bs.as_ref().unwrap().shallow_clone()];
        let mut opt_a = Adam::new(params(&a), 1e-2);
        let x = Tensor::randn([8, 3], (Kind::Float, Device::Cpu));
        for _ in 0..5 {
            opt_a.backward_step(&a.forward(&x).sum(Kind::Float));
        }
        tch::no_grad(|| vs_b.copy(&vs_a)).unwrap();
        let mut opt_b = Adam::new(params(&b), 1e-2);
        let (m, v) = opt_a.moments();
        opt_b.restore(opt_a.step, &m, &v).unwrap();
        for _ in 0..5 {
            opt_a.backward_step(&a.forward(&x).sum(Kind::Float));
            opt_b.backward_step(&b.forward(&x).sum(Kind::Float));
        }
        assert!((&a.ws - &b.ws).abs().max().double_value(&[]) < 1e-7);
        assert!(opt_b.restore(1, &m[..1], &v).is_err());
    }
}
