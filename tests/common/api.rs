//! Helpers for the API integration tests: the actor station with zero robots (a virtual-only
//! swarm) behind the API, served on 127.0.0.1 port 0, on the system clock or on a manual
//! clock the test advances ([`Server::start_manual`], [`Server::advance_to_tick`]).
#![allow(dead_code)]

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use swarmlab::api::ActorStation;
use swarmlab::config::Config;
use swarmlab::station::time::Clock;
use swarmlab::station::StationHandle;

/// Polls `cond` every 5 ms until it holds or `timeout` (real time) passes; whether it held.
pub async fn poll_until<F: Future<Output = bool>>(
    timeout: Duration,
    mut cond: impl FnMut() -> F,
) -> bool {
    let t0 = Instant::now();
    loop {
        if cond().await {
            return true;
        }
        if t0.elapsed() >= timeout {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// A running server with its own data directory.
pub struct Server {
    pub base: String,
    pub ws: String,
    pub data: tempfile::TempDir,
    pub client: reqwest::Client,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    station: Option<StationHandle>,
    /// The station's clock and its tick period.
    pub clock: Clock,
    pub period: Duration,
}

impl Server {
    /// A station with no robots: a virtual-only swarm.
    pub async fn start() -> Self {
        Self::start_with_robots(0).await
    }

    /// A station with `k` in-process simulated robots (ids 1..=k) over loopback TCP.
    pub async fn start_with_robots(k: u16) -> Self {
        Self::start_with(k, swarmlab::api::ApiOptions::default(), &[]).await
    }

    /// As [`Server::start_with_robots`], with the API's token options and more `--set`
    /// overrides (e.g. the camera).
    pub async fn start_with(k: u16, options: swarmlab::api::ApiOptions, extra: &[&str]) -> Self {
        let scenarios = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/scenarios");
        Self::start_full(k, options, extra, scenarios).await
    }

    /// A station with `k` simulated robots whose actors decide by a manual clock: ticks fire
    /// only as the test advances it ([`Server::advance_to_tick`]).
    pub async fn start_manual(k: u16) -> Self {
        let scenarios = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/scenarios");
        let options = swarmlab::api::ApiOptions::default();
        Self::start_on(k, options, &[], scenarios, Clock::manual()).await
    }

    /// As [`Server::start_with`], with presets from `scenarios` (which need not exist).
    pub async fn start_full(
        k: u16,
        options: swarmlab::api::ApiOptions,
        extra: &[&str],
        scenarios: PathBuf,
    ) -> Self {
        Self::start_on(k, options, extra, scenarios, Clock::system()).await
    }

    /// As [`Server::start_full`], the station on `clock`.
    pub async fn start_on(
        k: u16,
        options: swarmlab::api::ApiOptions,
        extra: &[&str],
        scenarios: PathBuf,
        clock: Clock,
    ) -> Self {
        let ids: Vec<String> = (1..=k).map(|i| i.to_string()).collect();
        let data = tempfile::tempdir().unwrap();
        let mut sets = vec![
            format!("robots.ids=[{}]", ids.join(",")),
            "robots.initial=[]".into(),
            "station.listen=\"127.0.0.1:0\"".into(),
            format!("station.data_root={:?}", data.path().display().to_string()),
        ];
        sets.extend(extra.iter().map(|s| s.to_string()));
        let cfg = Config::load(None, &sets).unwrap();
        let station = StationHandle::start_with_clock(cfg.clone(), clock.clone()).unwrap();
        let period = Duration::from_secs_f64(1.0 / station.cfg.station.tick_hz);
        // the simulated robots authenticate first (two round trips): wait until they are in
        let t0 = Instant::now();
        while station.cfg.station.spawn_sim_robots
            && t0.elapsed() < Duration::from_secs(10)
            && station
                .trial
                .send(swarmlab::station::trial::GetStatus)
                .await
                .is_ok_and(|s| s.robots.iter().any(|r| !r.connected))
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let api = ActorStation::connect(station.trial.clone(), cfg, scenarios)
            .await
            .unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let handle: Arc<dyn swarmlab::api::StationApi> = Arc::new(api);
        tokio::spawn(swarmlab::api::serve_with(
            listener,
            handle,
            options,
            async move {
                let _ = rx.await;
            },
        ));
        Self {
            base: format!("http://{addr}/api/v1"),
            ws: format!("ws://{addr}/api/v1/stream"),
            data,
            client: reqwest::Client::builder()
                .timeout(Duration::from_secs(30))
                .build()
                .unwrap(),
            stop: Some(tx),
            station: Some(station),
            clock,
            period,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.unwrap()
    }

    pub async fn post(&self, path: &str, body: serde_json::Value) -> reqwest::Response {
        self.client
            .post(self.url(path))
            .json(&body)
            .send()
            .await
            .unwrap()
    }

    pub async fn json(
        &self,
        method: reqwest::Method,
        path: &str,
        body: serde_json::Value,
    ) -> (u16, serde_json::Value) {
        let r = self
            .client
            .request(method, self.url(path))
            .json(&body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        let v = r.json().await.unwrap_or(serde_json::Value::Null);
        (status, v)
    }

    /// Starts a small, long trial (64 x 64 grid, 50 agents) and returns its id.
    pub async fn start_small(&self, extra: &[&str]) -> String {
        let mut overrides = vec!["grid.mesh=64", "agents.count=50", "sim.duration=1000"];
        overrides.extend_from_slice(extra);
        let r = self
            .post(
                "/trials",
                serde_json::json!({ "scenario": "monomodal-regulation", "overrides": overrides }),
            )
            .await;
        assert_eq!(
            r.status().as_u16(),
            201,
            "{}",
            r.text().await.unwrap_or_default()
        );
        let v: serde_json::Value = r.json().await.unwrap();
        v["id"].as_str().unwrap().to_string()
    }

    /// The status as JSON.
    pub async fn status(&self) -> serde_json::Value {
        self.get("/status").await.json().await.unwrap()
    }

    /// The status's tick.
    pub async fn tick(&self) -> u64 {
        self.status().await["tick"].as_u64().unwrap_or(0)
    }

    /// The status's tick and overrun count.
    async fn tick_and_overruns(&self) -> (u64, u64) {
        let st = self.status().await;
        let n = |k: &str| st[k].as_u64().unwrap_or(0);
        (n("tick"), n("overruns"))
    }

    /// Advances the manual clock one period at a time until the status reports at least
    /// `tick` ticks. After each period it waits (bounded) for what that period did: a tick
    /// that completes, or an overrun (a period skipped while the previous tick was still in
    /// flight, or a tick fired late).
    pub async fn advance_to_tick(&self, tick: u64) {
        let t0 = Instant::now();
        loop {
            let (now, overruns) = self.tick_and_overruns().await;
            if now >= tick {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "the clock's advance did not reach tick {tick} (at {now})"
            );
            self.clock.advance(self.period);
            poll_until(Duration::from_secs(1), || async {
                let (t, o) = self.tick_and_overruns().await;
                t > now || o > overruns
            })
            .await;
        }
    }

    /// Waits until the status reports at least `tick` ticks.
    pub async fn wait_tick(&self, tick: u64) {
        let t0 = Instant::now();
        loop {
            let v: serde_json::Value = self.get("/status").await.json().await.unwrap();
            if v["tick"].as_u64().unwrap_or(0) >= tick {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "loop did not reach tick {tick}: {v}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

/// Whether robot `id` is held in a `GET /robots` (or a status's `robots`) list.
pub fn held(robots: &serde_json::Value, id: &str) -> bool {
    robots
        .as_array()
        .and_then(|a| a.iter().find(|r| r["id"] == id))
        .and_then(|r| r["held"].as_bool())
        .unwrap_or_else(|| panic!("robot {id} not in {robots}"))
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(st) = self.station.take() {
            st.shutdown();
        }
    }
}
