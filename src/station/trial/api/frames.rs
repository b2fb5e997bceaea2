//! The operator API's view of each tick: the latest-wins frame (positions, robots, references,
//! metrics, the live parameters), the density grid refreshed every [`DENSITY_EVERY`] ticks, and
//! the summary's API fields and plots when the trial ends.

use std::sync::Arc;
use std::time::Instant;

use actix::prelude::*;

use super::{ended, Pending, DENSITY_EVERY, DENSITY_SIDE};
use crate::config::params::LiveParams;
use crate::model::{DensityGrid, Frame, FrameMetrics, Reference, RobotPose};
use crate::station::trial::{Lifecycle, Trial};
use crate::units::SCALE;

impl Trial {
    /// Hook after tick `seq` completed: publishes its frame (latest wins) and refreshes the
    /// density grid every [`DENSITY_EVERY`] ticks without waiting for it.
    pub(in crate::station) fn api_publish(&mut self, seq: u64, t: f64, ctx: &mut Context<Self>) {
        let out = &self.last;
        let now = Instant::now();
        if let Some(prev) = self.api.last_frame.replace(now) {
            let dt = (now - prev).as_secs_f64();
            if dt > 0.0 {
                let r = 1.0 / dt;
                self.api.rate_hz = if self.api.rate_hz > 0.0 {
                    0.9 * self.api.rate_hz + 0.1 * r
                } else {
                    r
                };
            }
        }
        let (ts, es, kls) = &mut self.api.series;
        ts.push(t);
        es.push(out.ebar_pct);
        kls.push(out.kl);
        if seq % DENSITY_EVERY == 0 && !self.api.density_busy {
            self.api.density_busy = true;
            let n = DENSITY_SIDE.min(self.cfg.grid.mesh / 2);
            let reply = self.controller.arena_density(n);
            ctx.spawn(reply.into_actor(self).map(move |res, act, _| {
                act.api.density_busy = false;
                if let Ok((desired, estimated)) = res {
                    act.api.density_seq += 1;
                    act.api.density = Some(Arc::new(DensityGrid {
                        seq: act.api.density_seq,
                        tick: seq,
                        n: (desired.len() as f64).sqrt().round() as usize,
                        desired,
                        estimated,
                    }));
                }
            }));
        }
        let Some(tx) = &self.api.frames else { return };
        // frames are in scenario units: the arena is [-pi, pi)^2
        let s = |q: [f64; 2]| vec![q[0] / SCALE, q[1] / SCALE];
        let p = &self.positions;
        let agents = p[..2 * self.n_virtual]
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
                    observed: self.observed.observed(slot.id),
                });
            }
        }
        let unobserved = self
            .slots
            .iter()
            .filter(|s| self.links.contains_key(&s.id) && !self.observed.observed(s.id))
            .map(|s| s.id.to_string())
            .collect();
        let modes = match &self.api.desired {
            Some(d) => d.means(t).iter().map(|(m, _)| m[..2].to_vec()).collect(),
            None => Vec::new(),
        };
        let frame = Frame {
            trial: self.api.id.clone(),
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
            tick_rate_hz: self.api.rate_hz,
            density: self.api.density.clone(),
            params: Some(LiveParams::of(&self.cfg)),
            desired: self.api.desired_spec.clone(),
            paused: self.api.paused,
        };
        tx.send_replace(Arc::new(frame));
    }

    /// Hook when the trial stops or fails: answers queued changes, completes summary.json
    /// with the API's fields and draws the plots.
    pub(in crate::station) fn api_finished(&mut self) {
        for p in self.api.pending.drain(..) {
            let (Pending::Params(_, r) | Pending::Desired(_, r)) = p;
            let _ = r.send(Err(ended()));
        }
        let reason = self.api.stop_reason.take().unwrap_or_else(|| {
            if self.state == Lifecycle::Failed {
                "failed".into()
            } else {
                "completed".into()
            }
        });
        let Some(dir) = self.out_dir.clone() else {
            return;
        };
        let mut v = self.summary_json();
        if let Some(o) = v.as_object_mut() {
            // the recording's own name, never the server's absolute path
            let name = dir.file_name().map(|n| n.to_string_lossy().into_owned());
            o.insert("out_dir".into(), name.into());
            o.insert("bandwidth".into(), self.cfg.density.bandwidth.into());
            o.insert("speed_limit".into(), self.cfg.control.speed_limit.into());
            o.insert("id".into(), self.api.id.clone().into());
            o.insert("reason".into(), reason.into());
            o.insert("ticks".into(), self.tick.into());
            o.insert("kp".into(), self.cfg.control.kp.into());
            o.insert("law".into(), self.cfg.control.law.to_string().into());
            o.insert("agents".into(), self.cfg.agents.count.into());
        }
        let _ = std::fs::write(
            dir.join("summary.json"),
            serde_json::to_string_pretty(&v).unwrap_or_default(),
        );
        if self.cfg.output.plots {
            let (ts, es, kls) = &self.api.series;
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
    }
}
