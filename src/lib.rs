//! swarmlab: a mixed-reality swarm robotics station steered by continuification control.
//!
//! # Layout
//!
//! Layers from the bottom up; a module may import only from the layers below it (and the
//! firmware's `swarmlab-protocol` crate, which every layer shares with the robots):
//!
//! - [`continuum`]: pure numerics of the controller (grids, FFT plans, kernels, the density
//!   estimate, desired densities, control laws, metrics, a steppable closed loop). No actors,
//!   clocks or I/O.
//! - [`robotics`]: pure robot-side control (unicycle, feedback linearisation, the CBF safety
//!   QP, motor calibration fits). Imports `continuum` only for shared geometry.
//! - [`config`]: the one validated configuration tree (embedded `config/default.toml`, a
//!   scenario file, `--set` overrides, `SWARMLAB__*` environment), its ranges and checks.
//! - [`obs`]: tracing set-up and the lock-free metrics registry.
//! - [`vision`] (feature `vision`): OpenCV capture, ArUco detection, calibration, a synthetic
//!   camera. Imports `config` and `robotics`.
//! - [`trial`]: headless trials (`trial run`), recordings and their replay, plots; [`bench`],
//!   [`snapshot`]: the numerics benchmark and one-shot controller evaluation.
//! - [`station`]: the running system, actix actors on a clocked tick: `camera/` (sources and
//!   their messages), the trial supervisor and its per-tick pipeline, robot links, recorder,
//!   shutdown. [`robot_sim`] runs the firmware's robot core over TCP for simulated robots;
//!   [`jitter`] probes the host's real-time headroom.
//! - [`sweep`]: parameter sweeps (the Cartesian product of `--vary` lists x seeds as headless
//!   or lockstep station trials, locally or as a Slurm array job; `sweep.csv` and plots).
//!   Imports `config`, `trial` and `station`.
//! - [`api`]: the axum HTTP and WebSocket API and the embedded dashboard, over the station.
//!
//! The binary's `commands/` (one file per subcommand) sits on top and `main.rs` dispatches.
pub mod api;
pub mod bench;
pub mod config;
pub mod continuum;
pub mod headless;
pub mod jitter;
pub mod obs;
pub mod recording;
pub mod robot_sim;
pub mod robotics;
pub mod snapshot;
pub mod station;
pub mod sweep;
#[cfg(feature = "vision")]
pub mod vision;
