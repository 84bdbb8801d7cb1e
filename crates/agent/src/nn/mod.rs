//! Building blocks of the learner: distributions (symlog, twohot, unimix categoricals,
//! bounded normal, Bernoulli), returns (lambda-returns, percentile normaliser), the
//! optimiser with global-norm clipping, and layers.

pub mod dist;
pub mod layers;
pub mod optim;
pub mod returns;
