//! Observability: tracing setup ([`logging`]), the station's lock-free metrics registry
//! ([`registry`]) and the Prometheus text exposition format it is served in ([`exposition`]).

pub mod exposition;
pub mod logging;
pub mod registry;

pub use registry::{Counter, Histogram, StationMetrics};
