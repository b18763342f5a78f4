//! Flat parameter buffers: one network's parameters live as views into one contiguous tensor,
//! and their gradients in a second one, so that an optimizer step, a soft target update and the
//! weights broadcast are a few operations over one tensor instead of one per layer.
//!
//! The views are the network's own named variables (`l1.weight`, `l1.bias`, ...), taken in the
//! protocol's order (per layer the row-major [out, in] weight, then the bias): safetensors files
//! keep their per-layer names, and an actor's buffer is the broadcast layout as it stands.
//! This room holds values and gradients; it knows nothing of layers or optimizers.

use tch::{Device, Kind, Tensor};

/// Views of a flat `buffer` in `shapes`, end to end.
fn views_of(buffer: &Tensor, shapes: &[Vec<i64>]) -> Vec<Tensor> {
    let mut offset = 0;
    shapes
        .iter()
        .map(|shape| {
            let numel: i64 = shape.iter().product();
            offset += numel;
            buffer.narrow(0, offset - numel, numel).view(shape.as_slice())
        })
        .collect()
}

/// The parameters of one network in one buffer, with a gradient buffer of the same layout.
#[derive(Debug)]
pub struct FlatParameters {
    /// Every parameter, end to end (no gradient of its own).
    values: Tensor,
    /// d loss / d values of the latest backward pass (see `backprop`).
    gradients: Tensor,
    /// The parameters as the network uses them: leaves of autograd whose data are views of
    /// `values`.
    views: Vec<Tensor>,
    /// The same views without autograd, for passes written out (`backprop`).
    value_views: Vec<Tensor>,
    /// Views of `gradients` in the parameters' shapes.
    gradient_views: Vec<Tensor>,
    /// Page-locked host copy of `values` for the broadcast, on devices other than the CPU.
    host_staging: Option<Tensor>,
}

impl FlatParameters {
    /// Moves `variables` (in this order) into one buffer: each keeps its value, shape, name and
    /// gradient tracking, and from now on its data are a view of the buffer.
    pub fn adopt(variables: Vec<Tensor>) -> Self {
        let device = variables.first().map_or(Device::Cpu, Tensor::device);
        let total: i64 = variables.iter().map(|v| v.numel() as i64).sum();
        let values = Tensor::zeros([total], (Kind::Float, device));
        let gradients = values.zeros_like();
        let shapes: Vec<Vec<i64>> = variables.iter().map(Tensor::size).collect();
        let (value_views, gradient_views) = (views_of(&values, &shapes), views_of(&gradients, &shapes));
        let views = variables
            .into_iter()
            .zip(&value_views)
            .map(|(mut variable, view)| {
                tch::no_grad(|| view.shallow_clone().copy_(&variable));
                variable.set_data(view);
                variable
            })
            .collect();
        Self { gradients, values, views, value_views, gradient_views, host_staging: None }
    }

    /// Moves the parameters into `values` and their gradients into `gradients` (each [len],
    /// typically one row of a stack of several networks' buffers, see `stacked`): the values
    /// are copied over, and from now on every view is one of the new buffers.
    pub fn move_into(&mut self, values: Tensor, gradients: Tensor) {
        assert_eq!((values.size(), gradients.size()), (vec![self.len() as i64], vec![self.len() as i64]), "buffers of this network's length");
        tch::no_grad(|| {
            values.shallow_clone().copy_(&self.values);
            gradients.shallow_clone().copy_(&self.gradients);
        });
        let shapes: Vec<Vec<i64>> = self.views.iter().map(Tensor::size).collect();
        self.value_views = views_of(&values, &shapes);
        self.gradient_views = views_of(&gradients, &shapes);
        for (variable, view) in self.views.iter_mut().zip(&self.value_views) {
            variable.set_data(view);
        }
        (self.values, self.gradients, self.host_staging) = (values, gradients, None);
    }

    /// The whole buffer, [len].
    pub fn values(&self) -> &Tensor {
        &self.values
    }

    /// The gradient buffer, [len], in the layout of [`Self::values`].
    pub fn gradients(&self) -> &Tensor {
        &self.gradients
    }

    /// The parameters as the network uses them, in buffer order.
    pub fn views(&self) -> &[Tensor] {
        &self.views
    }

    /// The parameters' values as views of the buffer that autograd does not track, in buffer
    /// order.
    pub fn value_views(&self) -> &[Tensor] {
        &self.value_views
    }

    /// The parameters' gradients as views of the gradient buffer, in buffer order: a pass that
    /// writes into them writes the buffer an optimizer step reads.
    pub fn gradient_views(&self) -> &[Tensor] {
        &self.gradient_views
    }

    /// Number of values of each parameter, in buffer order.
    pub fn numels(&self) -> Vec<usize> {
        self.views.iter().map(Tensor::numel).collect()
    }

    pub fn len(&self) -> usize {
        self.values.numel()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Writes d loss / d parameters into the gradient buffer by autograd (TD3's and SAC's
    /// updates, and the reference the written-out passes are tested against). Only these
    /// parameters' gradients are computed (autograd's `grad` over them, not `backward`): a loss
    /// that runs through another network computes none of that network's parameter gradients
    /// and leaves its gradient fields untouched.
    pub fn compute_gradients(&mut self, loss: &Tensor) {
        let per_parameter = Tensor::run_backward(&[loss], &self.views, false, false);
        let flat: Vec<Tensor> = per_parameter.iter().map(|g| g.view([-1])).collect();
        let _ = Tensor::cat_out(&self.gradients, &flat, 0);
    }

    /// The gradients of `loss` with respect to every parameter of every one of `networks`,
    /// each into its own gradient buffer, from one backward pass (zero for a parameter the
    /// loss does not depend on).
    pub fn compute_gradients_jointly(loss: &Tensor, networks: &mut [&mut FlatParameters]) {
        let inputs: Vec<Tensor> = networks.iter().flat_map(|n| n.views.iter().map(Tensor::shallow_clone)).collect();
        let mut per_parameter = Tensor::run_backward(&[loss], &inputs, false, false).into_iter();
        for net in networks.iter_mut() {
            let flat: Vec<Tensor> = per_parameter.by_ref().zip(&net.views).take(net.views.len()).map(|(g, p)| if g.defined() { g.view([-1]) } else { p.detach().zeros_like().view([-1]) }).collect();
            let _ = Tensor::cat_out(&net.gradients, &flat, 0);
        }
    }

    /// values <- values + weight (source - values), in one operation.
    pub fn lerp_towards(&mut self, source: &FlatParameters, weight: f64) {
        let _ = self.values.lerp_(&source.values, weight);
    }

    /// Overwrites every value with `source`'s (same layout).
    pub fn copy_from(&mut self, source: &FlatParameters) {
        self.values.copy_(&source.values);
    }

    /// The values in host memory, read with one copy out of the buffer (none on the CPU: the
    /// slice is the buffer itself).
    pub fn host_values(&mut self) -> &[f32] {
        let host = if self.values.device() == Device::Cpu {
            &self.values
        } else {
            let device = self.values.device();
            let staging = self.host_staging.get_or_insert_with(|| Tensor::zeros([self.values.numel() as i64], (Kind::Float, Device::Cpu)).pin_memory(device));
            staging.copy_(&self.values);
            staging
        };
        // SAFETY: the slice borrows `self` mutably, so no operation of ours writes the buffer
        // (or its staging copy) while it lives.
        unsafe { crate::host_memory::values(host) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
    }

    fn parameters() -> FlatParameters {
        tch::manual_seed(0);
        let opts = (Kind::Float, Device::Cpu);
        let variables = vec![Tensor::randn([3, 2], opts).set_requires_grad(true), Tensor::randn([3], opts).set_requires_grad(true)];
        FlatParameters::adopt(variables)
    }

    #[test]
    fn views_alias_the_buffer_both_ways_and_keep_their_values_in_order() {
        let _generator = crate::test_generator::hold();
        tch::manual_seed(0);
        let opts = (Kind::Float, Device::Cpu);
        let (w, b) = (Tensor::randn([3, 2], opts), Tensor::randn([3], opts));
        let expected = [values(&w), values(&b)].concat();
        let mut flat = FlatParameters::adopt(vec![w.set_requires_grad(true), b.set_requires_grad(true)]);
        assert_eq!(values(flat.values()), expected, "weight then bias, row-major");
        assert_eq!(flat.numels(), vec![6, 3]);
        assert!(flat.value_views().iter().zip(flat.views()).all(|(v, w)| !v.requires_grad() && v.data_ptr() == w.data_ptr() && v.size() == w.size()), "untracked views of the same values");
        let _ = flat.gradient_views()[1].shallow_clone().fill_(5.0);
        assert_eq!(values(flat.gradients()), [vec![0.0; 6], vec![5.0; 3]].concat(), "gradient views write the gradient buffer");
        assert!(flat.views().iter().all(Tensor::requires_grad), "still leaves that track gradients");

        // A write through the buffer shows in the view...
        let _ = tch::no_grad(|| flat.values.narrow(0, 6, 3).fill_(7.0));
        assert_eq!(values(&flat.views()[1]), vec![7.0; 3]);
        // ...and one through the view in the buffer.
        let mut weight = flat.views()[0].shallow_clone();
        let _ = tch::no_grad(|| weight.fill_(-1.0));
        assert_eq!(values(flat.values()), [vec![-1.0; 6], vec![7.0; 3]].concat());
        assert_eq!(flat.host_values(), [vec![-1.0; 6], vec![7.0; 3]].concat().as_slice());
    }

    #[test]
    fn gradients_land_in_the_buffer_and_only_for_its_own_parameters() {
        let mut flat = parameters();
        let other = FlatParameters::adopt(vec![Tensor::ones([3], (Kind::Float, Device::Cpu)).set_requires_grad(true)]);
        let x = Tensor::from_slice(&[1.0f32, 2.0]);
        // loss = sum(other * (W x + b)): d/dW = other x^T, d/db = other.
        let loss = (&other.views()[0] * (flat.views()[0].mv(&x) + &flat.views()[1])).sum(Kind::Float);
        flat.compute_gradients(&loss);
        assert_eq!(values(flat.gradients()), vec![1.0, 2.0, 1.0, 2.0, 1.0, 2.0, 1.0, 1.0, 1.0]);
        assert!(!other.views()[0].grad().defined(), "no gradient for the other network's parameter");
        assert_eq!(values(other.gradients()), vec![0.0; 3]);
    }
}
