//! [`ActorStation`]: the [`StationApi`] of the actix station. Each method is a message to
//! the `Supervisor` (`src/station/trial/api.rs`) and an awaited reply; trial history
//! and downloads are read from the recordings under `station.data_root`; `subscribe` hands
//! out the `watch` channel the supervisor publishes one frame per tick into.
//!
//! Here: the handle, its connection and the ask/reply plumbing. Beside it: [`checks`] (a
//! request checked before it is sent), [`trials`] (starting a trial, the trial history),
//! [`station_api`] (the [`StationApi`] operations), [`store`] (scenarios, deleting and
//! comparing recordings), [`calibrate`] (motor calibration, at once or as a job).

mod calibrate;
mod checks;
mod station_api;
mod store;
mod trials;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use actix::prelude::*;
use tokio::sync::watch;

use super::handle::*;
use crate::config::Config;
use crate::station::live_check;
use crate::station::metrics::GetMetrics;
use crate::station::trial::api::{
    ApiSnapshot, ApplyLiveChange, GetApiSnapshot, GetScratch, InstallFrames,
};
use crate::station::trial::{StopTrial, Supervisor};
use crate::station::GetCameraView;

/// How long a message to the supervisor may take.
const REPLY_TIMEOUT: Duration = Duration::from_secs(10);

/// The operator API's view of a running actix station; cheap to clone.
#[derive(Debug, Clone)]
pub struct ActorStation {
    pub(super) trial: Addr<Supervisor>,
    pub(super) base: Arc<Config>,
    pub(super) scenarios_dir: PathBuf,
    pub(super) data_root: PathBuf,
    frames: watch::Receiver<Arc<Frame>>,
    metrics: Arc<crate::obs::StationMetrics>,
    start_lock: Arc<tokio::sync::Mutex<()>>,
    /// Live changes one at a time: each is checked and applied before the next is checked.
    live_lock: Arc<tokio::sync::Mutex<()>>,
    /// Motor calibrations running or done.
    pub(super) jobs: Arc<super::jobs::Jobs>,
    camera: crate::station::camera::view::CameraView,
}

pub(super) fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

pub(super) fn internal(e: impl std::fmt::Display) -> StationError {
    StationError::Internal(e.to_string())
}

impl ActorStation {
    /// Connects to the supervisor `trial` of a station started with `base`; trials are
    /// recorded under `base.station.data_root`, presets come from `scenarios_dir`.
    pub async fn connect(
        trial: Addr<Supervisor>,
        base: Config,
        scenarios_dir: impl Into<PathBuf>,
    ) -> Result<Self, StationError> {
        let (tx, frames) = watch::channel(Arc::new(Frame::default()));
        let metrics = match tokio::time::timeout(REPLY_TIMEOUT, trial.send(GetMetrics)).await {
            Ok(Ok(m)) => m,
            _ => {
                return Err(StationError::Unavailable(
                    "the station did not answer".into(),
                ))
            }
        };
        let camera = match tokio::time::timeout(REPLY_TIMEOUT, trial.send(GetCameraView)).await {
            Ok(Ok(v)) => v,
            _ => {
                return Err(StationError::Unavailable(
                    "the station did not answer".into(),
                ))
            }
        };
        let scenarios_dir: PathBuf = scenarios_dir.into();
        if !scenarios_dir.is_dir() {
            tracing::warn!(dir = %scenarios_dir.display(), "no scenario directory: only the built-in and uploaded scenarios are offered");
        }
        let me = Self {
            metrics,
            trial,
            data_root: PathBuf::from(&base.station.data_root),
            base: Arc::new(base),
            scenarios_dir,
            frames,
            start_lock: Arc::new(tokio::sync::Mutex::new(())),
            live_lock: Arc::new(tokio::sync::Mutex::new(())),
            jobs: Default::default(),
            camera,
        };
        me.ask(InstallFrames(tx)).await?;
        Ok(me)
    }

    /// A live change on its one path ([`live_check`]): checked on a scratch copy of the
    /// running controller (off the runtime), then applied by the supervisor at the next tick
    /// boundary; one change at a time.
    async fn live_change(&self, change: live_check::LiveChange) -> Result<Applied, StationError> {
        let _one = self.live_lock.lock().await;
        let scratch = match self.ask::<GetScratch>(GetScratch).await? {
            Ok(s) => s,
            Err(no_trial) => {
                // out of range is 422 whether or not a trial runs; a valid change is 409
                change.check_ranges_on(&self.base)?;
                return Err(no_trial);
            }
        };
        let checked = change.clone();
        tokio::task::spawn_blocking(move || live_check::check(&scratch, &checked))
            .await
            .map_err(internal)??;
        self.ask(ApplyLiveChange(change)).await?
    }

    pub(super) async fn ask<M>(&self, msg: M) -> Result<M::Result, StationError>
    where
        M: Message + Send + 'static,
        M::Result: Send,
        Supervisor: Handler<M>,
    {
        match tokio::time::timeout(REPLY_TIMEOUT, self.trial.send(msg)).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(StationError::Unavailable(format!("station: {e}"))),
            Err(_) => Err(StationError::Unavailable(
                "the station did not answer".into(),
            )),
        }
    }

    pub(super) async fn snapshot(&self) -> Result<ApiSnapshot, StationError> {
        self.ask(GetApiSnapshot).await
    }

    /// The id of the live trial, if one is starting or running.
    pub(super) async fn running_id(&self) -> Option<String> {
        let s = self.snapshot().await.ok()?;
        let live = matches!(
            s.status.state,
            crate::station::trial::Lifecycle::Starting | crate::station::trial::Lifecycle::Running
        );
        s.id.filter(|_| live)
    }

    /// Ends the live trial (if any) so its recording is complete; for shutdown.
    pub async fn shutdown(&self) {
        if let Some(id) = self.running_id().await {
            let _ = self
                .ask(StopTrial {
                    id: Some(id),
                    reason: "shutdown".into(),
                })
                .await;
        }
    }
}
