//! Building blocks of the learner: distributions (symlog, twohot, unimix categoricals,
//! bounded normal, Bernoulli), returns (lambda-returns, percentile normaliser), the
//! optimiser with global-norm clipping, layers, and the actor's entropy floors.

pub mod dist;
pub mod entropy_floor;
pub mod layers;
pub mod optim;
pub mod returns;
