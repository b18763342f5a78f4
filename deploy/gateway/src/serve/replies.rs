//! Answers to remote hosts' queries, sent from a thread per host: Zenoh blocks a reply to a
//! host whose link is down (until its transport gives up), and that must hold up neither the
//! gateway's loop (which has to notice the cut) nor the other hosts' acknowledgements.

use std::collections::HashMap;
use std::sync::mpsc::{Sender, channel};
use zenoh::Wait;
use zenoh::query::Query;

/// A query, the key its answer goes out on, and the answer (bytes, or a refusal's reason).
type Answer = (Query, String, Result<Vec<u8>, String>);

/// Each host's reply thread.
#[derive(Default)]
pub struct Replies {
    threads: HashMap<String, Sender<Answer>>,
}

impl Replies {
    /// Answers `query` on `key` from `host`'s thread (started on its first reply).
    pub fn send(&mut self, host: &str, query: Query, key: String, answer: Result<Vec<u8>, String>) {
        let tx = self.threads.entry(host.to_string()).or_insert_with(|| {
            let (tx, rx) = channel::<Answer>();
            std::thread::spawn(move || {
                for (query, key, answer) in rx {
                    let result = match answer {
                        Ok(bytes) => query.reply(key, bytes).wait(),
                        Err(reason) => query.reply_err(reason).wait(),
                    };
                    if let Err(e) = result {
                        tracing::debug!("a reply did not go out (its host is gone and sends again when back): {e}");
                    }
                }
            });
            tx
        });
        // The thread ends only with the gateway.
        let _ = tx.send((query, key, answer));
    }
}
