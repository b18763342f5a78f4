//! Compatibility between actor and critic (eq. 9-13 of the paper), with the similarity
//! indices of Tang et al. 2020, "Similarity of neural networks with gradients".
//!
//! For each layer l of a network, on the same N replay samples for both networks, with Phi_f
//! the layer's outputs (N x d_f) and Phi_g the gradients of the network's scalar output
//! (critic: Q(s, a); actor: the sum of its actions) with respect to them (N x d_g):
//!   K = K_f (Hadamard) K_g,   K_f = Phi_f Phi_f^T,  K_g = Phi_g Phi_g^T      (N x N)
//! sketched to M x M with one shared count sketch S (M x N, one random +-1 per column) as
//!   K_S = (S U)(S U)^T,  U = the rows f_i (Kronecker) g_i, centered by their mean,
//! which is S K S^T for the centered K: U is the feature map of the Hadamard kernel. (Sketching
//! the two factors apart, (S Phi_f)(S Phi_f)^T (Hadamard) (S Phi_g)(S Phi_g)^T, does not
//! approximate the index: on 1000 samples its per-pair CKA was off by up to 0.33.) Then, with
//! H the centering matrix,
//!   cka(K1, K2) = <H K1 H, H K2 H>_F / (|H K1 H|_F |H K2 H|_F)
//!   nbs(K1, K2) = tr((A^1/2 B A^1/2)^1/2) / sqrt(tr A tr B),  A = H K1 H, B = H K2 H
//! (the sum of the square roots of the eigenvalues of A B). A network pair's score sums the
//! index over all pairs of layers. The matrix work runs in libtorch's linalg, in f64.

use crate::networks::{ActorNet, CriticNet};
use crate::replay::ReplayBuffer;
use rand::seq::index;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Device, Kind, Tensor};

/// A count sketch (Clarkson-Woodruff) from N samples to M buckets.
#[derive(Debug)]
pub struct CountSketch {
    buckets: Tensor,
    signs: Tensor,
    /// [M, C]: the samples of each bucket, padded with sample 0 up to C, the largest bucket's
    /// size.
    members: Tensor,
    /// [M, C, 1]: their signs, 0 for padding (which so adds nothing).
    member_signs: Tensor,
    m: usize,
}

impl CountSketch {
    pub fn new(n: usize, m: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let buckets: Vec<i64> = (0..n).map(|_| rng.random_range(0..m as i64)).collect();
        let signs: Vec<f32> = (0..n).map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 }).collect();
        Self::from_assignment(&buckets, &signs, m)
    }

    /// The identity "sketch" (M = N, sample i alone in bucket i): the exact, unsketched kernel.
    pub fn identity(n: usize) -> Self {
        let buckets: Vec<i64> = (0..n as i64).collect();
        Self::from_assignment(&buckets, &vec![1.0; n], n)
    }

    fn from_assignment(buckets: &[i64], signs: &[f32], m: usize) -> Self {
        let mut groups = vec![Vec::new(); m];
        for (i, &b) in buckets.iter().enumerate() {
            groups[b as usize].push(i);
        }
        let c = groups.iter().map(Vec::len).max().unwrap_or(0).max(1);
        let mut members = vec![0i64; m * c];
        let mut member_signs = vec![0.0f32; m * c];
        for (p, group) in groups.iter().enumerate() {
            for (k, &i) in group.iter().enumerate() {
                members[p * c + k] = i as i64;
                member_signs[p * c + k] = signs[i];
            }
        }
        Self {
            buckets: Tensor::from_slice(buckets),
            signs: Tensor::from_slice(signs).view([-1, 1]),
            members: Tensor::from_slice(&members).view([m as i64, c as i64]),
            member_signs: Tensor::from_slice(&member_signs).view([m as i64, c as i64, 1]),
            m,
        }
    }

    /// S Phi for Phi of shape [N, d]: each sample's row, signed, added to its bucket.
    pub fn apply(&self, phi: &Tensor) -> Tensor {
        let d = phi.size()[1];
        let mut out = Tensor::zeros([self.m as i64, d], (phi.kind(), Device::Cpu));
        let _ = out.index_add_(0, &self.buckets, &(phi * self.signs.to_kind(phi.kind())));
        out
    }

    /// S U for U the rows f_i (Kronecker) g_i minus their mean, without forming U (N x d_f d_g):
    /// bucket p gets F_p^T diag(s_p) G_p - (sum of s_p) mean(U).
    /// All buckets at once: one batched product of the padded [M, C, d] member blocks (padding
    /// points at sample 0 with sign 0, so it adds nothing), then the centering as one in-place
    /// rank-1 update.
    pub fn apply_kronecker_centered(&self, f: &Tensor, g: &Tensor) -> Tensor {
        let n = f.size()[0] as f64;
        let (df, dg) = (f.size()[1], g.size()[1]);
        let (m, c) = (self.m as i64, self.members.size()[1]);
        let members = self.members.flatten(0, -1);
        let mut fp = f.index_select(0, &members).view([m, c, df]);
        fp *= &self.member_signs;
        let gp = g.index_select(0, &members).view([m, c, dg]);
        let mut blocks = fp.transpose(1, 2).bmm(&gp).view([m, df * dg]);
        let mean = (f.transpose(0, 1).matmul(g) / n).view([df * dg]);
        let counts = self.member_signs.sum_dim_intlist(1, false, Kind::Float).view([m]);
        let _ = blocks.addr_(&counts.neg(), &mean);
        blocks
    }

    /// The dense M x N matrix S (tests).
    pub fn matrix(&self) -> Tensor {
        let n = self.buckets.size()[0];
        self.apply(&Tensor::eye(n, (Kind::Float, Device::Cpu)))
    }
}

/// H K H.
pub fn center(k: &Tensor) -> Tensor {
    let row = k.mean_dim(1, true, Kind::Double);
    let col = k.mean_dim(0, true, Kind::Double);
    k - &row - &col + k.mean(Kind::Double)
}

/// Centered kernel alignment of two kernels.
pub fn cka(k1: &Tensor, k2: &Tensor) -> f64 {
    cka_centered(&center(k1), &center(k2))
}

/// Normalized Bures similarity of two kernels.
pub fn nbs(k1: &Tensor, k2: &Tensor) -> f64 {
    let a = center(k1);
    nbs_centered(&psd_sqrt(&a), &a, &center(k2))
}

fn cka_centered(a: &Tensor, b: &Tensor) -> f64 {
    let num = (a * b).sum(Kind::Double).double_value(&[]);
    let den = a.square().sum(Kind::Double).sqrt().double_value(&[]) * b.square().sum(Kind::Double).sqrt().double_value(&[]);
    ratio_or_zero(num, den)
}

/// nbs from A^1/2, A and B (all centered): sum sqrt(max(0, eig(A^1/2 B A^1/2))) / sqrt(tr A tr B).
fn nbs_centered(a_half: &Tensor, a: &Tensor, b: &Tensor) -> f64 {
    let c = a_half.matmul(b).matmul(a_half);
    let c = (&c + c.transpose(0, 1)) / 2.0;
    // Kernels of networks gone non-finite have no eigenvalues: their score is NaN, not a crash.
    let Ok(eig) = c.f_linalg_eigvalsh("L") else { return f64::NAN };
    let num = eig.clamp_min(0.0).sqrt().sum(Kind::Double).double_value(&[]);
    let den = (a.trace().double_value(&[]) * b.trace().double_value(&[])).sqrt();
    ratio_or_zero(num, den)
}

/// `num / den`, 0 for a kernel that is zero (`den` = 0), NaN for one gone non-finite.
fn ratio_or_zero(num: f64, den: f64) -> f64 {
    if den == 0.0 { 0.0 } else { num / den }
}

/// The square root of a symmetric positive semi-definite matrix (negative rounding-error
/// eigenvalues clipped to 0); NaN where the decomposition fails (a matrix with non-finite entries).
pub fn psd_sqrt(a: &Tensor) -> Tensor {
    let sym = (a + a.transpose(0, 1)) / 2.0;
    let Ok((values, vectors)) = sym.f_linalg_eigh("L") else { return a.full_like(f64::NAN) };
    (&vectors * values.clamp_min(0.0).sqrt().unsqueeze(0)).matmul(&vectors.transpose(0, 1))
}

/// The sketched kernel of each layer (f64, M x M), from the layer outputs and the gradient of
/// `scalar` (a sum over the samples of the network's scalar output) with respect to them.
fn layer_kernels(outputs: [Tensor; 3], scalar: &Tensor, sketch: &CountSketch) -> [Tensor; 3] {
    let grads = Tensor::run_backward(&[scalar], &outputs, false, false);
    let kernel = |f: &Tensor, g: &Tensor| {
        let su = tch::no_grad(|| sketch.apply_kronecker_centered(&f.detach(), g));
        su.matmul(&su.transpose(0, 1)).to_kind(Kind::Double)
    };
    let [f1, f2, f3] = &outputs;
    [kernel(f1, &grads[0]), kernel(f2, &grads[1]), kernel(f3, &grads[2])]
}

/// Per-layer kernels of the actor on `obs`: outputs and d(sum of actions)/d(layer output).
pub fn actor_kernels(actor: &ActorNet, obs: &Tensor, sketch: &CountSketch) -> [Tensor; 3] {
    let outputs = actor.layer_outputs(obs);
    let scalar = outputs[2].sum(Kind::Float);
    layer_kernels(outputs, &scalar, sketch)
}

/// Per-layer kernels of the critic on `(obs, action)`: outputs and dQ/d(layer output).
pub fn critic_kernels(critic: &CriticNet, obs: &Tensor, action: &Tensor, sketch: &CountSketch) -> [Tensor; 3] {
    let outputs = critic.layer_outputs(obs, action);
    let scalar = outputs[2].sum(Kind::Float);
    layer_kernels(outputs, &scalar, sketch)
}

/// Scores of a pair of networks: the sums over layer pairs and the per-pair matrices
/// (`pairs[i][j]`: layer i of the first network against layer j of the second).
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Scores {
    pub cka: f64,
    pub nbs: f64,
    pub cka_pairs: [[f64; 3]; 3],
    pub nbs_pairs: [[f64; 3]; 3],
}

/// cka and nbs over every pair of layers of two networks' kernels.
pub fn scores(first: &[Tensor; 3], second: &[Tensor; 3]) -> Scores {
    let a: Vec<Tensor> = first.iter().map(center).collect();
    let a_half: Vec<Tensor> = a.iter().map(psd_sqrt).collect();
    let b: Vec<Tensor> = second.iter().map(center).collect();
    let mut s = Scores { cka: 0.0, nbs: 0.0, cka_pairs: [[0.0; 3]; 3], nbs_pairs: [[0.0; 3]; 3] };
    for i in 0..3 {
        for (j, bj) in b.iter().enumerate() {
            s.cka_pairs[i][j] = cka_centered(&a[i], bj);
            s.nbs_pairs[i][j] = nbs_centered(&a_half[i], &a[i], bj);
            s.cka += s.cka_pairs[i][j];
            s.nbs += s.nbs_pairs[i][j];
        }
    }
    s
}

/// Which replay rows the scores use: `samples` of them drawn without replacement (0 = all).
pub fn sample_rows(replay: &ReplayBuffer, samples: usize, seed: u64) -> Vec<usize> {
    let n = replay.len();
    if samples == 0 || samples >= n {
        return (0..n).collect();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = index::sample(&mut rng, n, samples).into_vec();
    rows.sort_unstable();
    rows
}

/// Actor-versus-critic scores on replay rows (the paper's Fig. 5 and 13): both networks on
/// the same states, the critic at the stored actions.
pub fn actor_critic_scores(actor: &ActorNet, critic: &CriticNet, replay: &ReplayBuffer, rows: &[usize], buckets: usize, seed: u64) -> Scores {
    let batch = replay.gather(rows, Device::Cpu);
    let sketch = CountSketch::new(rows.len(), buckets, seed);
    let ka = actor_kernels(actor, &batch.obs, &sketch);
    let kc = critic_kernels(critic, &batch.obs, &batch.action, &sketch);
    scores(&ka, &kc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::{ActorLayout, NetworkInit};

    fn randn(rows: i64, cols: i64) -> Tensor {
        Tensor::randn([rows, cols], (Kind::Double, Device::Cpu))
    }

    fn gram(x: &Tensor) -> Tensor {
        x.matmul(&x.transpose(0, 1))
    }

    #[test]
    fn kernels_gone_non_finite_score_nan_instead_of_failing() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(2);
        let k = gram(&randn(20, 3));
        let broken = k.full_like(f64::NAN);
        assert!(nbs(&broken, &k).is_nan() && nbs(&k, &broken).is_nan() && cka(&broken, &k).is_nan());
        assert!(psd_sqrt(&broken).isnan().all().int64_value(&[]) == 1);
    }

    #[test]
    fn indices_of_a_kernel_with_itself_are_one_and_random_pairs_lie_in_the_unit_interval() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(1);
        let k = gram(&randn(40, 7));
        assert!((cka(&k, &k) - 1.0).abs() < 1e-9);
        assert!((nbs(&k, &k) - 1.0).abs() < 1e-6);
        for d in [1, 3, 20, 60] {
            let (k1, k2) = (gram(&randn(40, d)), gram(&randn(40, 5)));
            let (c, n) = (cka(&k1, &k2), nbs(&k1, &k2));
            assert!((0.0..=1.0 + 1e-9).contains(&c), "cka {c}");
            assert!((0.0..=1.0 + 1e-9).contains(&n), "nbs {n}");
        }
    }

    #[test]
    fn indices_are_invariant_to_isotropic_scaling_and_orthogonal_rotation() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(2);
        let (x, y) = (randn(30, 6), randn(30, 4));
        let (k1, k2) = (gram(&x), gram(&y));
        let (c, n) = (cka(&k1, &k2), nbs(&k1, &k2));
        assert!((cka(&(&k1 * 7.5), &(&k2 * 0.01)) - c).abs() < 1e-9);
        assert!((nbs(&(&k1 * 7.5), &(&k2 * 0.01)) - n).abs() < 1e-6);
        let (q, _) = Tensor::linalg_qr(&randn(6, 6), "reduced");
        let rotated = gram(&x.matmul(&q));
        assert!((cka(&rotated, &k2) - c).abs() < 1e-9);
        assert!((nbs(&rotated, &k2) - n).abs() < 1e-6);
    }

    #[test]
    fn nbs_equals_the_eigenvalue_form_of_the_product() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(3);
        let (a, b) = (center(&gram(&randn(12, 5))), center(&gram(&randn(12, 9))));
        let product = a.matmul(&b);
        let eig = product.linalg_eigvals();
        let real = eig.real().clamp_min(0.0).sqrt().sum(Kind::Double).double_value(&[]);
        let expected = real / (a.trace().double_value(&[]) * b.trace().double_value(&[])).sqrt();
        let ours = nbs_centered(&psd_sqrt(&a), &a, &b);
        assert!((ours - expected).abs() < 1e-6, "{ours} vs {expected}");
        // and the matrix square root form, tr((A^1/2 B A^1/2)^1/2)
        let half = psd_sqrt(&a);
        let root = psd_sqrt(&half.matmul(&b).matmul(&half));
        let trace_form = root.trace().double_value(&[]) / (a.trace().double_value(&[]) * b.trace().double_value(&[])).sqrt();
        assert!((ours - trace_form).abs() < 1e-6);
    }

    #[test]
    fn the_sketch_has_exactly_one_signed_one_per_column() {
        let _generator = crate::test_generator::hold();
        let sketch = CountSketch::new(500, 16, 4);
        let s = sketch.matrix().to_kind(Kind::Double);
        assert_eq!(s.size(), vec![16, 500]);
        let nonzero = s.ne(0.0).to_kind(Kind::Int64).sum_dim_intlist(0, false, Kind::Int64);
        assert_eq!(Vec::<i64>::try_from(nonzero).unwrap(), vec![1; 500]);
        let abs_sum = s.abs().sum_dim_intlist(0, false, Kind::Double);
        assert!(f64::try_from((abs_sum - 1.0).abs().max()).unwrap() < 1e-12);
        // Applying the sketch equals multiplying by its matrix.
        let phi = randn(500, 3);
        assert!(f64::try_from((sketch.apply(&phi) - s.matmul(&phi)).abs().max()).unwrap() < 1e-9);
        // The Kronecker form equals S times the explicit centered Kronecker rows.
        let (f, g) = (randn(500, 3).to_kind(Kind::Float), randn(500, 2).to_kind(Kind::Float));
        let u = (f.unsqueeze(2) * g.unsqueeze(1)).view([500, 6]);
        let u = &u - u.mean_dim(0, true, Kind::Float);
        let direct = s.matmul(&u.to_kind(Kind::Double));
        let ours = sketch.apply_kronecker_centered(&f, &g).to_kind(Kind::Double);
        assert!(f64::try_from((direct - ours).abs().max()).unwrap() < 1e-4);
    }

    #[test]
    fn gradient_kernels_use_gradients_with_respect_to_the_layer_outputs() {
        let _generator = crate::test_generator::hold();
        // On a tiny critic, K_g of layer 2 must be the Gram of dQ/dh2, checked by finite
        // differences of Q through the last layer.
        tch::manual_seed(5);
        let critic = CriticNet::new(Device::Cpu, 2, 1, 3, NetworkInit::Pytorch);
        let obs = Tensor::randn([4, 2], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([4, 1], (Kind::Float, Device::Cpu));
        let outputs = critic.layer_outputs(&obs, &act);
        let scalar = outputs[2].sum(Kind::Float);
        let grads = Tensor::run_backward(&[&scalar], &outputs, false, false);
        let h2 = critic.layer_outputs(&obs, &act)[1].detach();
        let last = |h: &Tensor| critic.mlp.layers()[2].ws.matmul(&h.transpose(0, 1)).transpose(0, 1) + critic.mlp.layers()[2].bs.as_ref().unwrap();
        let eps = 1e-3;
        for k in 0..3 {
            let bump = Tensor::zeros([4, 3], (Kind::Float, Device::Cpu));
            let _ = bump.narrow(1, k, 1).fill_(eps);
            let fd = tch::no_grad(|| (last(&(&h2 + &bump)) - last(&(&h2 - &bump))) / (2.0 * eps));
            let diff = f64::try_from((fd.squeeze_dim(1) - grads[1].narrow(1, k, 1).squeeze_dim(1)).abs().max()).unwrap();
            assert!(diff < 1e-3, "unit {k}: {diff}");
        }
        // dQ/dQ = 1: the last layer's gradient kernel is all ones.
        assert!(f64::try_from((&grads[2] - 1.0).abs().max()).unwrap() < 1e-6);
    }

    #[test]
    fn sketched_scores_approach_the_exact_scores() {
        let _generator = crate::test_generator::hold();
        // Exact: N x N kernels without a sketch (the identity "sketch" keeps every sample);
        // N = 1000 keeps the exact eigen decompositions quick.
        tch::manual_seed(6);
        let layout = ActorLayout::new(5, 64, 1);
        let actor = ActorNet::new(Device::Cpu, layout, NetworkInit::Pytorch);
        let critic = CriticNet::new(Device::Cpu, 5, 1, 64, NetworkInit::Pytorch);
        let n = 1000;
        let obs = Tensor::randn([n, 5], (Kind::Float, Device::Cpu));
        let act = Tensor::rand([n, 1], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let exact_sketch = CountSketch::identity(n as usize);
        let exact = scores(&actor_kernels(&actor, &obs, &exact_sketch), &critic_kernels(&critic, &obs, &act, &exact_sketch));
        let sketched = scores(&actor_kernels(&actor, &obs, &CountSketch::new(n as usize, 256, 7)), &critic_kernels(&critic, &obs, &act, &CountSketch::new(n as usize, 256, 7)));
        let worst_cka = (0..3).flat_map(|i| (0..3).map(move |j| (i, j))).map(|(i, j)| (exact.cka_pairs[i][j] - sketched.cka_pairs[i][j]).abs()).fold(0.0, f64::max);
        let worst_nbs = (0..3).flat_map(|i| (0..3).map(move |j| (i, j))).map(|(i, j)| (exact.nbs_pairs[i][j] - sketched.nbs_pairs[i][j]).abs()).fold(0.0, f64::max);
        eprintln!("sketch 1000 -> 256: worst per-pair |cka - exact| {worst_cka:.4}, |nbs - exact| {worst_nbs:.4}; sums {:.3}/{:.3} vs {:.3}/{:.3}", sketched.cka, sketched.nbs, exact.cka, exact.nbs);
        assert!(worst_cka < 0.15, "{worst_cka}");
        assert!(worst_nbs < 0.15, "{worst_nbs}");
    }
}
