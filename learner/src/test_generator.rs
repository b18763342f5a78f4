//! One lock over libtorch's random generator for the tests. tch has a single global generator
//! (`tch::manual_seed` seeds it, every random initialization and `Tensor::rand*` draws from it)
//! and cargo runs a crate's tests on several threads, so a test that seeds and then draws could
//! see another test's draw in between. Every test that seeds or draws holds `hold()` for its
//! whole body; a test's own helpers seed with `tch::manual_seed` under that same hold.

use std::sync::{Mutex, MutexGuard, PoisonError};

static GENERATOR: Mutex<()> = Mutex::new(());

/// Holds the generator until dropped; a test that failed while holding it does not fail the others.
pub fn hold() -> MutexGuard<'static, ()> {
    GENERATOR.lock().unwrap_or_else(PoisonError::into_inner)
}
