//! The controller thread's loop: wait (warming up before a real-time deadline by recomputing
//! the last tick until the deadline nears), take the tick's inputs, apply the live changes
//! queued before them, compute and publish the inputs, then the metrics once the trial asks
//! for them; density grids the operator API asks for are answered while waiting.

use std::sync::atomic::Ordering;
use std::time::Instant;

use crate::station::realtime::repeat_before;

use super::{downsample_inner, ControllerUpdate, Exchange, Shared, TickMetrics, Workspace};

/// Marks the exchange dead when the thread ends for any reason (a panic included), so that
/// the trial's waits end with an error instead of hanging.
struct DeadOnExit<'a>(&'a Shared);

impl Drop for DeadOnExit<'_> {
    fn drop(&mut self) {
        self.0.lock().dead = true;
        self.0.control_ready.wake();
        self.0.metrics_ready.wake();
    }
}

impl Workspace {
    /// The control part of the tick: desired density, estimate, field, sampling.
    fn compute(&mut self) {
        let (rd, rdt) = self.controller.desired_buffers();
        if !self.desired.evaluate(self.input.t, rd, rdt) {
            // a held target: the core reuses its part of the flux
            self.controller.desired_unchanged();
        }
        self.controller.estimate(&self.input.density_positions);
        self.controller.compute_for(&self.input.sample_positions);
        let n = self.input.sample_positions.len();
        self.control.clear();
        self.control.resize(n, 0.0);
        self.controller
            .sample(&self.input.sample_positions, &mut self.control);
    }

    /// An attached external controller's answer in place of the built-in inputs.
    fn external(&mut self) -> super::external::Outcome {
        self.external
            .step(&self.input, &self.controller, &mut self.control)
    }

    /// Recomputes the last tick's fields from the same inputs: the same result, warm caches.
    fn warm_up(&mut self) {
        self.controller.estimate(&self.input.density_positions);
        self.controller.compute_for(&self.input.sample_positions);
    }

    /// ||e||^2, E and KL over the arena's nodes.
    fn metrics(&mut self) -> TickMetrics {
        let mask = &self.mask;
        let l2_error_sq = self.controller.l2_error_sq_where(|i| mask[i]);
        TickMetrics {
            l2_error_sq,
            ebar_pct: self.tracker.update(l2_error_sq),
            kl: self.controller.kl_where(|i| mask[i]),
        }
    }

    fn apply(&mut self, c: ControllerUpdate) {
        match c {
            ControllerUpdate::Params(p) => self.controller.set_params(p),
            ControllerUpdate::Bandwidth(s) => self.controller.set_bandwidth(s),
            ControllerUpdate::Desired(d) => self.desired = *d,
            ControllerUpdate::Attach(c) => self.external.attach(c.0),
            ControllerUpdate::Release => self.external.release(),
        }
    }

    fn answer_density(&self, n: usize, reply: super::DensityReply) {
        let m = self.grid.mesh();
        let n = n.clamp(1, (m / 2).max(1));
        let _ = reply.send((
            downsample_inner(m, self.controller.rho_d(), n),
            downsample_inner(m, self.controller.rho(), n),
        ));
    }
}

/// Waits until the exchange holds an input (returned locked) or the handle asks to stop (None).
fn wait_for_input<'a>(
    ws: &mut Workspace,
    shared: &'a Shared,
    next_deadline: Option<Instant>,
    have_last: bool,
) -> Option<std::sync::MutexGuard<'a, Exchange>> {
    let mut warmed = false;
    let mut s = shared.lock();
    loop {
        if s.stop {
            return None;
        }
        if let Some((n, reply)) = s.density.take() {
            drop(s);
            ws.answer_density(n, reply);
            s = shared.lock();
            continue;
        }
        if s.has_input {
            return Some(s);
        }
        let warm_at = match (ws.warm, next_deadline) {
            (Some(w), Some(d)) if have_last && !warmed => d.checked_sub(w).map(|at| (at, d)),
            _ => None,
        };
        let Some((at, deadline)) = warm_at else {
            s = shared.wake.wait(s).unwrap_or_else(|p| p.into_inner());
            continue;
        };
        let now = Instant::now();
        if now < at {
            s = shared
                .wake
                .wait_timeout(s, at - now)
                .map(|r| r.0)
                .unwrap_or_else(|p| p.into_inner().0);
            continue;
        }
        drop(s);
        // recompute until one more would end past the deadline: the host runs this code at
        // full speed only after a few milliseconds of it, not after one recomputation
        let last = ws.last_compute;
        let runs = repeat_before(
            deadline,
            last,
            || shared.input_flag.load(Ordering::Acquire),
            || ws.warm_up(),
        );
        shared.warm_ups.fetch_add(runs, Ordering::Relaxed);
        warmed = true;
        // stay on the core until the deadline, then sleep: past it the station's own threads
        // (clock, camera, trial) need the cores, and a spinner here kept them off one of the
        // two for up to its spin (ticks fired 2 ms late)
        while !shared.input_flag.load(Ordering::Acquire) && Instant::now() < deadline {
            std::hint::spin_loop();
        }
        s = shared.lock();
    }
}

/// Waits until the trial asks for tick `seq`'s metrics (true), or a next input or a stop
/// comes first (false: the tick was abandoned and its metrics are not computed). Density
/// requests are answered meanwhile.
fn metrics_asked(ws: &Workspace, shared: &Shared, seq: u64) -> bool {
    let mut s = shared.lock();
    loop {
        if s.metrics_wanted == Some(seq) {
            return true;
        }
        if s.stop || s.has_input {
            return false;
        }
        if let Some((n, reply)) = s.density.take() {
            drop(s);
            ws.answer_density(n, reply);
            s = shared.lock();
            continue;
        }
        s = shared.wake.wait(s).unwrap_or_else(|p| p.into_inner());
    }
}

/// The thread's body; returns when the handle is dropped.
pub(super) fn run(mut ws: Workspace, shared: &Shared) {
    let _dead = DeadOnExit(shared);
    let mut next_deadline = None;
    let mut have_last = false;
    while let Some(mut s) = wait_for_input(&mut ws, shared, next_deadline, have_last) {
        s.has_input = false;
        shared.input_flag.store(false, Ordering::Release);
        // the buffers trade places: the exchange keeps the last tick's (same capacity) for the
        // next submit to fill, the thread keeps this tick's for its warm-up
        std::mem::swap(&mut ws.input, &mut s.input);
        let seq = ws.input.seq;
        next_deadline = s.deadline.map(|d| d + ws.period);
        // live changes queued before this tick's input apply to it, in order
        for c in s.updates.drain(..) {
            ws.apply(c);
        }
        drop(s);

        let t0 = Instant::now();
        ws.compute();
        // the warm-up's estimate is the built-in compute's alone, not an external answer's wait
        ws.last_compute = t0.elapsed();
        let outcome = ws.external();
        let compute_us = t0.elapsed().as_secs_f64() * 1e6;
        {
            let mut s = shared.lock();
            std::mem::swap(&mut s.control, &mut ws.control);
            s.compute_us = compute_us;
            s.stop_robots = outcome.stop_robots;
            s.external = ws.external.status();
            if outcome.failure.is_some() {
                s.failure = outcome.failure;
            }
            s.control_seq = Some(seq);
        }
        shared.control_ready.wake();

        if metrics_asked(&ws, shared, seq) {
            let m = ws.metrics();
            {
                let mut s = shared.lock();
                s.metrics = m;
                s.metrics_seq = Some(seq);
            }
            shared.metrics_ready.wake();
        }
        have_last = true;
    }
}
