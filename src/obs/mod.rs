//! Observability: tracing setup ([`logging`]) and the station's lock-free metrics registry
//! ([`registry`], served in the Prometheus text format at `/metrics`).

pub mod logging;
pub(crate) mod registry;

pub use registry::{Counter, Histogram, StationMetrics};
