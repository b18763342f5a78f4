//! The learner's ports: what the loop receives (the actors' input, their episode summaries,
//! the evaluator's answers) and sends (weights, evaluation requests, wake-ups), behind one
//! trait so that the loop runs on the run's shared-memory services or, in its tests, on
//! in-memory queues. This module opens the services; it holds no run state.

use anyhow::{Context, Result};
use cocrit_protocol::messages::{EpisodeSummary, EvalRequestHeader, EvalResultHeader, WeightsHeader};
use cocrit_protocol::services::{self, RunServices, SlicePublisher};
use cocrit_protocol::RunNamespace;
use iceoryx2::port::update_connections::UpdateConnections;
use std::path::Path;
use std::time::Duration;

/// What the learner loop sends and receives.
pub trait Ports {
    /// The header of what the actors send: transition batches or on-policy segments.
    type Input: Copy;

    /// Hands the next input that has arrived (header and rows) to `take`; None if none has.
    fn receive_input<R>(&mut self, take: impl FnOnce(Self::Input, &[f32]) -> R) -> Result<Option<R>>;
    /// The next episode summary that has arrived.
    fn receive_episode(&mut self) -> Result<Option<EpisodeSummary>>;
    /// Hands the next evaluation result that has arrived (header and payload) to `take`.
    fn receive_eval_result<R>(&mut self, take: impl FnOnce(EvalResultHeader, &[f32]) -> R) -> Result<Option<R>>;
    /// Publishes the weights the actors act with.
    fn publish_weights(&mut self, header: WeightsHeader, params: &[f32]) -> Result<()>;
    /// Publishes a request to the evaluator.
    fn publish_eval_request(&mut self, header: EvalRequestHeader, params: &[f32]) -> Result<()>;
    /// Sleeps until an actor notifies or `limit` passes.
    fn wait(&mut self, limit: Duration) -> Result<()>;
    /// Wakes the actors that wait for the weights just sent. A lost wake-up costs a waiting
    /// actor at most its next look (1 ms), never the weights, so its error is not one.
    fn wake_actors(&mut self);
    /// Whether a stop (SIGINT, SIGTERM) was requested.
    fn stop_requested(&self) -> bool;
    /// Connects the weights and request publishers to subscribers that came meanwhile.
    fn update_connections(&mut self);
    /// Connects the request publisher alone (while waiting for the last answers).
    fn update_eval_connections(&mut self);
}

/// A learner's ports on the run's services (the node last, so that it outlives them): the
/// actors' input (`H`: transition batches, or the on-policy segments), their episode summaries,
/// the weights broadcast, the evaluator's requests and results, and the wake-up.
pub struct ServicePorts<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default + Copy> {
    input: services::SliceSubscriber<H>,
    episodes: iceoryx2::port::subscriber::Subscriber<services::Ipc, EpisodeSummary, ()>,
    weights: SlicePublisher<WeightsHeader>,
    eval_requests: SlicePublisher<EvalRequestHeader>,
    eval_results: services::SliceSubscriber<EvalResultHeader>,
    wakeup: iceoryx2::port::listener::Listener<services::Ipc>,
    actor_wakeup: iceoryx2::port::notifier::Notifier<services::Ipc>,
    services: RunServices,
}

impl<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default + Copy> ServicePorts<H> {
    /// Opens the ports of the run in `run_dir`, the input on the service `input` opens.
    pub fn open(run_dir: &Path, param_count: usize, input: impl FnOnce(&RunServices) -> Result<services::SliceService<H>, services::ServiceError>) -> Result<Self> {
        let services = RunServices::new(RunNamespace::for_run_dir(run_dir)?, "learner")?;
        let episodes = services.episodes()?;
        let wakeup = services.learner_wakeup()?;
        Ok(Self {
            input: services::slice_subscriber(&input(&services)?)?,
            episodes: episodes.subscriber_builder().create().map_err(|e| anyhow::anyhow!("episode subscriber: {e:?}"))?,
            weights: services::latest_slice_publisher(&services.weights()?, param_count)?,
            eval_requests: services::latest_slice_publisher(&services.eval_requests()?, param_count)?,
            eval_results: services::slice_subscriber(&services.eval_results()?)?,
            wakeup: wakeup.listener_builder().create().map_err(|e| anyhow::anyhow!("wake-up listener: {e:?}"))?,
            actor_wakeup: services.actor_wakeup()?.notifier_builder().create().map_err(|e| anyhow::anyhow!("actor wake-up notifier: {e:?}"))?,
            services,
        })
    }
}

impl<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default + Copy> Ports for ServicePorts<H> {
    type Input = H;

    fn receive_input<R>(&mut self, take: impl FnOnce(H, &[f32]) -> R) -> Result<Option<R>> {
        let sample = self.input.receive().context("receiving the actors' input")?;
        Ok(sample.map(|s| take(*s.user_header(), s.payload())))
    }

    fn receive_episode(&mut self) -> Result<Option<EpisodeSummary>> {
        Ok(self.episodes.receive().context("receiving episode summaries")?.map(|s| *s.payload()))
    }

    fn receive_eval_result<R>(&mut self, take: impl FnOnce(EvalResultHeader, &[f32]) -> R) -> Result<Option<R>> {
        let sample = self.eval_results.receive().context("receiving evaluation results")?;
        Ok(sample.map(|s| take(*s.user_header(), s.payload())))
    }

    fn publish_weights(&mut self, header: WeightsHeader, params: &[f32]) -> Result<()> {
        publish(&self.weights, header, params)
    }

    fn publish_eval_request(&mut self, header: EvalRequestHeader, params: &[f32]) -> Result<()> {
        publish(&self.eval_requests, header, params)
    }

    fn wait(&mut self, limit: Duration) -> Result<()> {
        self.wakeup.timed_wait(|_| {}, limit).map_err(|e| anyhow::anyhow!("waiting for actors: {e:?}"))?;
        Ok(())
    }

    fn wake_actors(&mut self) {
        let _ = self.actor_wakeup.notify();
    }

    fn stop_requested(&self) -> bool {
        self.services.termination_requested()
    }

    fn update_connections(&mut self) {
        let _ = self.weights.update_connections();
        let _ = self.eval_requests.update_connections();
    }

    fn update_eval_connections(&mut self) {
        let _ = self.eval_requests.update_connections();
    }
}

/// Publishes `params` behind `header` on a latest-value slice service.
fn publish<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default>(tx: &SlicePublisher<H>, header: H, params: &[f32]) -> Result<()> {
    let mut sample = tx.loan_slice_uninit(params.len()).map_err(|e| anyhow::anyhow!("loaning a sample: {e:?}"))?;
    *sample.user_header_mut() = header;
    sample.write_from_slice(params).send().map_err(|e| anyhow::anyhow!("sending: {e:?}"))?;
    Ok(())
}
