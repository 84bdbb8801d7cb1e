//! Building blocks of the learner: distributions (symlog, twohot, unimix categoricals,
//! bounded normal, Bernoulli), returns (lambda-returns, percentile normaliser), the
//! optimiser with global-norm clipping, layers, and the first layers that gather over a
//! one-hot state.

pub mod dist;
pub mod features;
pub mod layers;
pub mod optim;
pub mod returns;
