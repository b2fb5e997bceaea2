//! The operator API's view of each tick: the latest-wins frame (positions, robots, references,
//! metrics, the live parameters), the density grid refreshed every [`DENSITY_EVERY`] ticks, and
//! the summary's API fields and plots when the trial ends.

use std::sync::Arc;
use std::time::Instant;

use actix::prelude::*;

use super::{ended, DENSITY_EVERY, DENSITY_SIDE};
use crate::config::params::LiveParams;
use crate::model::{DensityGrid, Frame, FrameMetrics, Reference, RobotPose};
use crate::station::trial::Supervisor;
use crate::units::SCALE;

impl Supervisor {
    /// Hook after tick `seq` completed: publishes its frame (latest wins) and refreshes the
    /// density grid every [`DENSITY_EVERY`] ticks without waiting for it.
    pub(in crate::station) fn api_publish(&mut self, seq: u64, t: f64, ctx: &mut Context<Self>) {
        self.api_rate_and_series(t);
        if seq.is_multiple_of(DENSITY_EVERY) && !self.run.api.density_busy {
            self.api_refresh_density(seq, ctx);
        }
        self.api_send_frame(seq, t);
    }

    /// The measured frame rate (an exponential average) and the E/KL history.
    fn api_rate_and_series(&mut self, t: f64) {
        let now = Instant::now();
        let api = &mut self.run.api;
        if let Some(prev) = api.last_frame.replace(now) {
            let dt = (now - prev).as_secs_f64();
            if dt > 0.0 {
                let r = 1.0 / dt;
                api.rate_hz = if api.rate_hz > 0.0 {
                    0.9 * api.rate_hz + 0.1 * r
                } else {
                    r
                };
            }
        }
        let (ts, es, kls) = &mut api.series;
        ts.push(t);
        es.push(self.run.last.ebar_pct);
        kls.push(self.run.last.kl);
    }

    /// Asks the controller thread for the downsampled density grids; the answer lands in the
    /// trial that asked (a later trial's run ignores it).
    fn api_refresh_density(&mut self, seq: u64, ctx: &mut Context<Self>) {
        self.run.api.density_busy = true;
        let n = DENSITY_SIDE.min(self.cfg.grid.mesh / 2);
        let reply = self.run.controller.arena_density(n);
        let asked_by = self.run.api.id.clone();
        ctx.spawn(reply.into_actor(self).map(move |res, act, _| {
            let api = &mut act.run.api;
            if api.id != asked_by {
                return;
            }
            api.density_busy = false;
            if let Ok((desired, estimated)) = res {
                api.density_seq += 1;
                api.density = Some(Arc::new(DensityGrid {
                    seq: api.density_seq,
                    tick: seq,
                    n: (desired.len() as f64).sqrt().round() as usize,
                    desired,
                    estimated,
                }));
            }
        }));
    }

    /// Builds this tick's frame and publishes it (latest wins).
    fn api_send_frame(&self, seq: u64, t: f64) {
        let out = &self.run.last;
        let Some(tx) = &self.frames else { return };
        // frames are in scenario units: the arena is [-pi, pi)^2
        let s = |q: [f64; 2]| vec![q[0] / SCALE, q[1] / SCALE];
        let p = &self.run.positions;
        let agents = p[..2 * self.run.n_virtual]
            .chunks_exact(2)
            .map(|q| s([q[0], q[1]]))
            .collect();
        let mut robots = Vec::new();
        let mut references = Vec::new();
        for slot in &self.slots {
            let r = slot.ref_index;
            if let Some(q) = p.get(2 * r..2 * r + 2) {
                let q = s([q[0], q[1]]);
                references.push(Reference {
                    id: slot.id.to_string(),
                    x: q[0],
                    y: q[1],
                });
            }
            if let Some(e) = slot.estimate {
                let q = s(self.arena.to_core([e.pose.x, e.pose.y]));
                robots.push(RobotPose {
                    id: slot.id.to_string(),
                    x: q[0],
                    y: q[1],
                    theta: e.pose.theta,
                    observed: self.run.observed.observed(slot.id),
                });
            }
        }
        let unobserved = self
            .slots
            .iter()
            .filter(|s| self.links.contains_key(&s.id) && !self.run.observed.observed(s.id))
            .map(|s| s.id.to_string())
            .collect();
        let modes = match &self.run.api.desired {
            Some(d) => d.means(t).iter().map(|(m, _)| m[..2].to_vec()).collect(),
            None => Vec::new(),
        };
        let frame = Frame {
            trial: self.run.api.id.clone(),
            tick: seq,
            t,
            dim: 2,
            agents,
            robots,
            unobserved,
            references,
            metrics: FrameMetrics {
                l2_error_sq: out.l2_error_sq,
                ebar_pct: out.ebar_pct,
                kl: out.kl,
            },
            modes,
            kp: self.cfg.control.kp,
            tick_rate_hz: self.run.api.rate_hz,
            density: self.run.api.density.clone(),
            params: Some(LiveParams::of(&self.cfg)),
            desired: self.run.api.desired_spec.clone(),
            paused: self.run.api.paused,
        };
        tx.send_replace(Arc::new(frame));
    }

    /// Hook when the trial ends: answers its queued changes.
    pub(in crate::station) fn api_finished(&mut self) {
        for p in self.run.api.pending.drain(..) {
            let _ = p.reply.send(Err(ended()));
        }
    }

    /// The trial's E(t) and KL plots into its recording (`output.plots`).
    pub(in crate::station) fn api_plots(&self, dir: &std::path::Path) {
        if !self.cfg.output.plots {
            return;
        }
        let (ts, es, kls) = &self.run.api.series;
        let plot = crate::recording::plots::series;
        let _ = plot(
            &dir.join("ebar.png"),
            "percentage error E(t)",
            "E (%)",
            &ts[..],
            &es[..],
        );
        let _ = plot(
            &dir.join("kl.png"),
            "KL divergence",
            "D_KL",
            &ts[..],
            &kls[..],
        );
    }

    /// The trial's id in the operator API (`None`: started by `trial run` or the first
    /// trial of `serve` before the API named it).
    pub(in crate::station) fn api_id(&self) -> Option<String> {
        self.run.api.id.clone()
    }
}
