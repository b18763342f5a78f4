//! The replay buffer: a ring of transition rows (the protocol's row layout), sampled
//! uniformly into minibatch tensors.

use cocrit_protocol::messages::TransitionRow;
use rand::Rng;
use tch::{Device, Kind, Tensor};

/// Fixed-capacity FIFO of transitions with uniform sampling.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    width: usize,
    capacity: usize,
    rows: Vec<f32>,
    next: usize,
    len: usize,
}

/// A minibatch as tensors: obs [B, obs], action [B, act], reward [B, 1], next_obs [B, obs],
/// terminated [B, 1] (1.0 for terminal), from_warmup [B, 1] (1.0 for a warm-up row). Every field
/// is a view of one buffer allocated once, so a batch is refilled in place update after update;
/// `states` is obs then next_obs, [2B, obs], for one forward pass over both.
#[derive(Debug)]
pub struct Batch {
    pub states: Tensor,
    pub obs: Tensor,
    pub next_obs: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub terminated: Tensor,
    pub from_warmup: Tensor,
    /// Env steps each row spans (1; up to N for D4PG's N-step rows): its bootstrap is discounted
    /// by gamma^steps.
    pub steps: Tensor,
    /// Rows that came from the warm-up, counted on the host while gathering.
    pub warmup_rows: usize,
    size: usize,
    /// Every field's values, end to end, where the networks are.
    storage: Tensor,
    /// Page-locked host copy of `storage` that rows are gathered into, on devices other than
    /// the CPU.
    host_staging: Option<Tensor>,
}

impl Batch {
    /// A batch of `size` rows on `device` (its values are those of the first fill).
    pub fn new(size: usize, obs_dim: usize, act_dim: usize, device: Device) -> Self {
        let (b, o, a) = (size as i64, obs_dim as i64, act_dim as i64);
        let storage = Tensor::zeros([b * (2 * o + a + 4)], (Kind::Float, device));
        let mut offset = 0;
        let mut field = |rows: i64, cols: i64| {
            let view = storage.narrow(0, offset, rows * cols).view([rows, cols]);
            offset += rows * cols;
            view
        };
        let states = field(2 * b, o);
        let (action, reward, terminated, from_warmup, steps) = (field(b, a), field(b, 1), field(b, 1), field(b, 1), field(b, 1));
        let host_staging = (device != Device::Cpu).then(|| storage.to_device(Device::Cpu).pin_memory(device));
        Self { obs: states.narrow(0, 0, b), next_obs: states.narrow(0, b, b), states, action, reward, terminated, from_warmup, steps, warmup_rows: 0, size, storage, host_staging }
    }

    pub fn size(&self) -> usize {
        self.size
    }

    /// The same batch, its tensors shared (what another thread of the learner reads).
    pub fn shallow_clone(&self) -> Self {
        let t = |t: &Tensor| t.shallow_clone();
        Self {
            states: t(&self.states),
            obs: t(&self.obs),
            next_obs: t(&self.next_obs),
            action: t(&self.action),
            reward: t(&self.reward),
            terminated: t(&self.terminated),
            from_warmup: t(&self.from_warmup),
            steps: t(&self.steps),
            warmup_rows: self.warmup_rows,
            size: self.size,
            storage: t(&self.storage),
            host_staging: self.host_staging.as_ref().map(t),
        }
    }

    /// Share of the batch's rows that came from the warm-up.
    pub fn warmup_share(&self) -> f64 {
        self.warmup_rows as f64 / self.size.max(1) as f64
    }
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        let width = TransitionRow::width(obs_dim, act_dim);
        Self { obs_dim, act_dim, width, capacity, rows: vec![0.0; capacity * width], next: 0, len: 0 }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    /// Checks a buffer read from a file against the run's sizes.
    pub fn validate(&self, capacity: usize, obs_dim: usize, act_dim: usize) -> anyhow::Result<()> {
        let width = TransitionRow::width(obs_dim, act_dim);
        anyhow::ensure!(
            self.obs_dim == obs_dim && self.act_dim == act_dim && self.width == width && self.capacity == capacity,
            "replay buffer of obs/act {}/{} and capacity {} does not fit this run ({obs_dim}/{act_dim}, {capacity})",
            self.obs_dim, self.act_dim, self.capacity
        );
        anyhow::ensure!(
            self.rows.len() == capacity * width && self.next < capacity && self.len <= capacity,
            "replay buffer state is inconsistent ({} floats, next {}, len {})",
            self.rows.len(), self.next, self.len
        );
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Stores one row (already validated), replacing the oldest when full.
    pub fn push_row(&mut self, row: &[f32]) {
        debug_assert_eq!(row.len(), self.width);
        let start = self.next * self.width;
        self.rows[start..start + self.width].copy_from_slice(row);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Stores every row of a validated batch payload.
    pub fn push_rows(&mut self, payload: &[f32]) {
        for row in payload.chunks_exact(self.width) {
            self.push_row(row);
        }
    }

    /// The `i`-th stored transition (0 = oldest still stored).
    pub fn get(&self, i: usize) -> TransitionRow<'_> {
        assert!(i < self.len, "replay index {i} out of range {}", self.len);
        let slot = (self.next + self.capacity - self.len + i) % self.capacity;
        TransitionRow::parse(&self.rows[slot * self.width..(slot + 1) * self.width], self.obs_dim, self.act_dim)
    }

    /// Every stored row, oldest first, as one [len, width] tensor.
    pub fn rows_tensor(&self) -> Tensor {
        let mut rows = Vec::with_capacity(self.len * self.width);
        for i in 0..self.len {
            self.get(i).append_to(&mut rows);
        }
        Tensor::from_slice(&rows).view([self.len as i64, self.width as i64])
    }

    /// A buffer holding the rows of a [len, width] tensor written by [`Self::rows_tensor`]; rows
    /// one float narrower (written before rows carried the steps they span) read as 1-step rows.
    pub fn from_rows_tensor(rows: &Tensor, obs_dim: usize, act_dim: usize) -> anyhow::Result<Self> {
        let width = TransitionRow::width(obs_dim, act_dim);
        let size = rows.size();
        let rows = match size.as_slice() {
            [_, w] if *w as usize == width => rows.shallow_clone(),
            [n, w] if *w as usize == width - 1 => Tensor::cat(&[rows.to_kind(tch::Kind::Float), Tensor::ones([*n, 1], (tch::Kind::Float, rows.device()))], 1),
            _ => anyhow::bail!("replay rows have shape {size:?}, expected [N, {width}] (or [N, {}] from before the steps column)", width - 1),
        };
        let data = Vec::<f32>::try_from(rows.to_kind(tch::Kind::Float).flatten(0, -1))?;
        let mut buffer = Self::new((size[0] as usize).max(1), obs_dim, act_dim);
        buffer.push_rows(&data);
        Ok(buffer)
    }

    /// Refills `batch` with transitions drawn uniformly with replacement.
    pub fn sample_into<R: Rng>(&self, batch: &mut Batch, rng: &mut R) {
        assert!(self.len > 0, "sampling an empty replay buffer");
        self.fill(batch, (0..batch.size).map(|_| rng.random_range(0..self.len)));
    }

    /// The transitions at `indices` (positions as in [`Self::get`]) as a new batch on `device`.
    pub fn gather(&self, indices: &[usize], device: Device) -> Batch {
        let mut batch = Batch::new(indices.len(), self.obs_dim, self.act_dim, device);
        self.fill(&mut batch, indices.iter().copied());
        batch
    }

    /// Writes the rows at `indices` (one per batch row) into the batch's memory, with one copy
    /// to the device where the batch lives elsewhere.
    fn fill(&self, batch: &mut Batch, indices: impl Iterator<Item = usize>) {
        let (o, a, b) = (self.obs_dim, self.act_dim, batch.size);
        let (action_at, reward_at) = (2 * b * o, 2 * b * o + b * a);
        let (terminated_at, warmup_at, steps_at) = (reward_at + b, reward_at + 2 * b, reward_at + 3 * b);
        let flag = |f: bool| if f { 1.0f32 } else { 0.0 };
        let host = batch.host_staging.as_mut().unwrap_or(&mut batch.storage);
        // SAFETY: the batch's tensors are not used while its memory is refilled (`batch` is
        // borrowed mutably, and an update's graph is gone once the update returns).
        let out = unsafe { crate::host_memory::values_mut(host) };
        let mut warmup_rows = 0;
        for (k, i) in indices.enumerate() {
            let row = self.get(i);
            out[k * o..(k + 1) * o].copy_from_slice(row.obs);
            out[(b + k) * o..(b + k + 1) * o].copy_from_slice(row.next_obs);
            out[action_at + k * a..action_at + (k + 1) * a].copy_from_slice(row.action);
            out[reward_at + k] = row.reward;
            out[terminated_at + k] = flag(row.terminated);
            out[warmup_at + k] = flag(row.from_warmup);
            out[steps_at + k] = row.steps as f32;
            warmup_rows += usize::from(row.from_warmup);
        }
        batch.warmup_rows = warmup_rows;
        if let Some(staging) = &batch.host_staging {
            batch.storage.copy_(staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn row(k: f32) -> Vec<f32> {
        let mut out = Vec::new();
        TransitionRow { obs: &[k, k + 0.1], action: &[-k], reward: k * 10.0, next_obs: &[k + 1.0, k + 1.1], terminated: k as i32 % 3 == 0, from_warmup: k < 2.0, steps: 1 + k as u32 }
            .append_to(&mut out);
        out
    }

    #[test]
    fn ring_keeps_the_newest_capacity_rows_in_order() {
        let mut buf = ReplayBuffer::new(4, 2, 1);
        for k in 0..6 {
            buf.push_row(&row(k as f32));
        }
        assert_eq!(buf.len(), 4);
        let rewards: Vec<f32> = (0..4).map(|i| buf.get(i).reward).collect();
        assert_eq!(rewards, vec![20.0, 30.0, 40.0, 50.0]);
        assert_eq!(buf.get(1).obs, &[3.0, 3.1]);
        assert!(buf.get(1).terminated);
    }

    #[test]
    fn gather_builds_aligned_tensors() {
        let mut buf = ReplayBuffer::new(10, 2, 1);
        let mut payload = Vec::new();
        for k in 0..5 {
            payload.extend(row(k as f32));
        }
        buf.push_rows(&payload);
        let batch = buf.gather(&[4, 0, 3], Device::Cpu);
        assert_eq!(batch.obs.size(), vec![3, 2]);
        assert_eq!(Vec::<f32>::try_from(batch.reward.flatten(0, -1)).unwrap(), vec![40.0, 0.0, 30.0]);
        assert_eq!(Vec::<f32>::try_from(batch.action.flatten(0, -1)).unwrap(), vec![-4.0, 0.0, -3.0]);
        assert_eq!(Vec::<f32>::try_from(batch.next_obs.flatten(0, -1)).unwrap(), vec![5.0, 5.1, 1.0, 1.1, 4.0, 4.1]);
        assert_eq!(Vec::<f32>::try_from(batch.terminated.flatten(0, -1)).unwrap(), vec![0.0, 1.0, 1.0]);
        assert_eq!(Vec::<f32>::try_from(batch.from_warmup.flatten(0, -1)).unwrap(), vec![0.0, 1.0, 0.0]);
        assert_eq!((batch.warmup_rows, batch.warmup_share()), (1, 1.0 / 3.0));
        assert_eq!(Vec::<f32>::try_from(batch.steps.flatten(0, -1)).unwrap(), vec![5.0, 1.0, 4.0]);
        assert_eq!(Vec::<f32>::try_from(batch.states.flatten(0, -1)).unwrap(), vec![4.0, 4.1, 0.0, 0.1, 3.0, 3.1, 5.0, 5.1, 1.0, 1.1, 4.0, 4.1]);
    }

    #[test]
    fn rows_tensor_round_trip() {
        let mut buf = ReplayBuffer::new(3, 2, 1);
        for k in 0..5 {
            buf.push_row(&row(k as f32));
        }
        let back = ReplayBuffer::from_rows_tensor(&buf.rows_tensor(), 2, 1).unwrap();
        assert_eq!(back.len(), 3);
        for i in 0..3 {
            assert_eq!(back.get(i), buf.get(i));
        }
        assert!(ReplayBuffer::from_rows_tensor(&buf.rows_tensor(), 3, 1).is_err());
        // Rows of a run from before the steps column read as 1-step rows.
        let narrow = buf.rows_tensor().narrow(1, 0, TransitionRow::width(2, 1) as i64 - 1);
        let old = ReplayBuffer::from_rows_tensor(&narrow, 2, 1).unwrap();
        for i in 0..3 {
            assert_eq!(old.get(i), TransitionRow { steps: 1, ..buf.get(i) });
        }
    }

    #[test]
    fn sampling_is_uniform_over_stored_rows() {
        let mut buf = ReplayBuffer::new(8, 2, 1);
        for k in 0..8 {
            buf.push_row(&row(k as f32));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut counts = [0usize; 8];
        let mut batch = Batch::new(64, 2, 1, Device::Cpu);
        let storage = batch.states.data_ptr();
        for _ in 0..200 {
            buf.sample_into(&mut batch, &mut rng);
            assert_eq!(batch.states.data_ptr(), storage, "refilled in place");
            for r in Vec::<f32>::try_from(batch.reward.flatten(0, -1)).unwrap() {
                counts[(r / 10.0) as usize] += 1;
            }
        }
        // 12800 draws, 1600 expected per row; 5 sigma is about 190.
        assert!(counts.iter().all(|&c| (1400..1800).contains(&c)), "{counts:?}");
    }
}
