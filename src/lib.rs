//! swarmlab: a mixed-reality swarm robotics station steered by continuification control.
//!
//! # Layout
//!
//! Layers from the bottom up; a module may import only from the layers below it (and the
//! firmware's `swarmlab-protocol` crate, which every layer shares with the robots):
//!
//! - [`continuum`]: pure numerics of the controller (grids, FFT plans, kernels, the density
//!   estimate, sampling, desired densities, control laws, metrics, a steppable closed loop).
//!   No actors, clocks or I/O.
//! - [`robotics`]: pure robot-side control (unicycle, feedback linearisation, the CBF safety
//!   QP, motor calibration fits).
//! - [`config`]: the one validated configuration tree (embedded `config/default.toml`, the one
//!   place defaults live; a scenario file, `--set` overrides, `SWARMLAB__*` environment), its
//!   one station check (`Config::validate_for_station`), live-parameter ranges, embedded
//!   scenario presets.
//! - [`obs`]: tracing set-up and the lock-free metrics registry.
//! - [`model`]: the data the station reports and the API serves (status, frames, live
//!   parameter patches, the station's errors), so neither layer imports the other for it.
//!   [`units`]: metres, scenario and core coordinates and the maps between them (the
//!   recording's replay and the station both convert with it). Both import only [`config`]
//!   and [`continuum`].
//! - [`vision`] (feature `vision`): OpenCV capture, ArUco detection, calibration, a synthetic
//!   camera.
//! - [`recording`]: the recording schema, its one writer and reader, `summary.json`, `trial
//!   check`, replay frames and plots. [`headless`]: trials of the virtual swarm as fast as the
//!   machine allows. [`bench`], [`snapshot`]: the numerics benchmark and a one-shot controller
//!   evaluation; [`jitter`]: the host's real-time probe.
//! - [`station`]: the running system, actix actors on a clocked tick: the clock and its
//!   deadline thread, `camera/` (sources and their messages), `controller/` (the controller's
//!   own thread and its allocation-free exchange), `trial/` (the supervisor over a pure tick
//!   stepper), `link/` (robot connections, write receipts), the recorder, shutdown, and
//!   `sim_robot` (the firmware's robot core over TCP for simulated robots).
//! - [`sweep`]: parameter sweeps (the product of `--vary` lists x seeds as headless or
//!   lockstep station trials, locally or as a Slurm array job; `sweep.csv` and plots).
//! - [`api`]: the axum HTTP and WebSocket API and the embedded dashboard, over the station.
//!
//! The binary's `commands/` (one file per subcommand) sits on top and `main.rs` dispatches.
pub mod api;
pub mod bench;
pub mod config;
pub mod continuum;
pub mod headless;
pub mod jitter;
pub mod model;
pub mod obs;
pub mod recording;
pub mod robotics;
pub mod snapshot;
pub mod station;
pub mod sweep;
pub mod units;
#[cfg(feature = "vision")]
pub mod vision;
