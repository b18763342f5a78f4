//! Fuzzes the shared-memory message validators (transition, weights, evaluation request and result headers) on arbitrary header bytes and f32 payloads.
#![no_main]

use arbitrary::Arbitrary;
use cocrit_protocol::messages::{EvalRequestHeader, EvalResultHeader, TransitionHeader, TransitionRow, WeightsHeader};
use libfuzzer_sys::fuzz_target;

/// A `#[repr(C)]` header of plain integer and float fields only, so that every bit pattern of
/// its size is a value: what a receiver finds in shared memory written by a foreign process.
///
/// # Safety
/// Only for types without padding, references, bools or enums.
unsafe trait Plain: Copy {
    fn from_bytes(bytes: &[u8]) -> Self {
        let mut raw = vec![0u8; std::mem::size_of::<Self>()];
        for (dst, src) in raw.iter_mut().zip(bytes) {
            *dst = *src;
        }
        // SAFETY: the buffer holds size_of::<Self>() bytes and every bit pattern is a Self.
        unsafe { std::ptr::read_unaligned(raw.as_ptr().cast::<Self>()) }
    }
}
unsafe impl Plain for TransitionHeader {}
unsafe impl Plain for WeightsHeader {}
unsafe impl Plain for EvalRequestHeader {}
unsafe impl Plain for EvalResultHeader {}

#[derive(Debug, Arbitrary)]
struct Input<'a> {
    /// The header's bytes (shorter inputs are padded with zeros).
    header: &'a [u8],
    /// The payload, any bit patterns (NaN and infinities included).
    payload: Vec<f32>,
    /// The receiver's expectations: observation and action sizes, layout hash, parameters.
    obs_dim: u16,
    act_dim: u16,
    layout_hash: u64,
    param_count: u32,
    /// Take the expectations from the header instead, to get past the first checks.
    trust_header: bool,
    /// Set the header's counts to fit the payload, to reach the per-value checks and Ok.
    fit_counts: bool,
}

fuzz_target!(|input: Input| {
    transition(&input);
    weights(WeightsHeader::from_bytes(input.header), &input);
    eval_request(&input);
    eval_result(&input);
});

fn transition(input: &Input) {
    let mut header = TransitionHeader::from_bytes(input.header);
    let (obs_dim, act_dim) =
        if input.trust_header { (header.obs_dim as usize, header.act_dim as usize) } else { (input.obs_dim as usize, input.act_dim as usize) };
    let width = TransitionRow::width(obs_dim, act_dim);
    if input.fit_counts {
        header.rows = (input.payload.len() / width) as u32;
    }
    let payload = if input.fit_counts { &input.payload[..header.rows as usize * width] } else { &input.payload[..] };
    match header.validate(payload, obs_dim, act_dim) {
        Ok(rows) => {
            assert_eq!(rows, header.rows as usize);
            assert!(rows > 0);
            assert_eq!((header.obs_dim as usize, header.act_dim as usize), (obs_dim, act_dim));
            assert_eq!(rows * width, payload.len());
            assert!(payload.iter().all(|v| v.is_finite()));
            for row in payload.chunks_exact(width) {
                let t = TransitionRow::parse(row, obs_dim, act_dim);
                assert_eq!((t.obs.len(), t.action.len(), t.next_obs.len()), (obs_dim, act_dim, obs_dim));
            }
        }
        Err(e) => drop(e.to_string()),
    }
}

fn weights(mut header: WeightsHeader, input: &Input) {
    let (layout_hash, param_count) =
        if input.trust_header { (header.layout_hash, header.param_count as usize) } else { (input.layout_hash, input.param_count as usize) };
    let mut payload = &input.payload[..];
    if input.fit_counts {
        payload = &payload[..payload.len().min(param_count)];
        header.param_count = payload.len() as u32;
    }
    match header.validate(payload, layout_hash, param_count) {
        Ok(()) => {
            assert_eq!(header.layout_hash, layout_hash);
            assert_eq!((header.param_count as usize, payload.len()), (param_count, param_count));
            assert!(payload.iter().all(|v| v.is_finite()));
        }
        Err(e) => drop(e.to_string()),
    }
}

/// An evaluation request is validated through the weights it carries (its episode count is
/// checked against the evaluator's limit in the evaluator itself).
fn eval_request(input: &Input) {
    let request = EvalRequestHeader::from_bytes(input.header);
    weights(request.weights, input);
}

fn eval_result(input: &Input) {
    let mut header = EvalResultHeader::from_bytes(input.header);
    let (obs_dim, act_dim) = (input.obs_dim as usize, input.act_dim as usize);
    let width = EvalResultHeader::probe_width(obs_dim, act_dim);
    let mut payload = &input.payload[..];
    if input.fit_counts {
        header.episodes = header.episodes.min((payload.len() / 2) as u32);
        let probe = payload.len() - 2 * header.episodes as usize;
        header.probe_rows = (probe / width) as u32;
        payload = &payload[..2 * header.episodes as usize + header.probe_rows as usize * width];
    }
    match header.probe(payload, obs_dim, act_dim) {
        Ok(probe) => {
            let episodes = 2 * header.episodes as usize;
            assert_eq!(probe.len(), header.probe_rows as usize * width);
            assert_eq!(episodes + probe.len(), payload.len());
            assert_eq!(probe.as_ptr(), payload[episodes..].as_ptr(), "the probe rows are the payload's tail");
            assert!(payload.iter().all(|v| v.is_finite()));
        }
        Err(e) => drop(e.to_string()),
    }
}
