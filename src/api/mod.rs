//! The operator API: axum HTTP + WebSocket under `/api/v1`, the embedded dashboard at `/`,
//! and the [`StationApi`] seam they run against ([`ActorStation`], the actix station).

pub mod actor;
pub mod camera;
pub mod error;
pub mod handle;
pub mod openapi;
pub mod replay;
pub mod routes;
pub mod stream;
pub mod web;

use std::net::SocketAddr;
use std::sync::Arc;

pub use actor::ActorStation;
pub use error::{ApiError, Problem};
pub use handle::{Frame, StationApi, StationError};
pub use routes::app;

/// Serves `app(station)` on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    station: Arc<dyn StationApi>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(
        listener,
        app(station).into_make_service_with_connect_info::<SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown)
    .await
}
