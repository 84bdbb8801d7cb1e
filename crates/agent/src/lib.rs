//! The learner: DreamerV3 (and DreamerV2 as a configuration of it) on libtorch.

pub mod agent;
pub mod behavior;
pub mod checkpoint;
pub mod config;
pub mod curiosity;
pub mod dream;
pub mod episode;
pub mod evaluate;
pub mod explore;
pub mod hold;
pub mod nn;
pub mod probe;
pub mod profile;
pub mod replay;
pub mod tb;
pub mod toy;
pub mod train;
pub mod update;
pub mod world_model;

/// Serialises the unit tests that run libtorch (every test module's tests that touch a
/// tensor hold it, rather than telling apart, test by test, which ones draw from the
/// generator). libtorch keeps one random generator per process and the test harness runs
/// tests on several threads, so a test that seeds it and compares two runs would otherwise
/// see the draws of whatever test ran beside it (as
/// `imagining_from_the_last_states_leaves_the_world_model_as_it_was` did under some
/// filters). A panicking test poisons the lock; the next one takes it anyway.
#[cfg(test)]
pub(crate) fn torch_serial() -> std::sync::MutexGuard<'static, ()> {
    static TORCH: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TORCH
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}
