//! Pure continuification numerics: grids, FFT plans, kernels, densities, control laws, metrics.
//!
//! Nothing here knows about actors, clocks or I/O: every function takes time and state as
//! inputs, so the controller can be stepped in a test exactly as the station steps it.

pub mod axes;
pub mod closed_loop;
pub mod density;
pub mod desired;
pub mod external;
pub mod fastmath;
pub mod fft;
pub mod grid;
mod image_fit;
pub mod kernel;
pub mod law;
pub mod metrics;
pub mod order;
pub mod pairwise;
pub mod product;
pub mod sampling;
pub mod stability;
pub mod swarm;
pub mod threads;

pub use closed_loop::{ClosedLoop, LoopSetup, TickReport};
pub use desired::{Desired, DesiredSpec, Mode, Segment};
pub use grid::Grid;
pub use kernel::{Kernel, KernelKind, KernelParams};
pub use law::{ControlParams, Controller, Law};
pub use metrics::{ErrorTracker, Metrics};
pub use sampling::Sampling;
pub use swarm::{Interaction, InteractionMethod};

#[cfg(test)]
mod checks;
