//! Replay of a recorded trial: reads the positions and metrics tables (CSV or Parquet) with
//! the recording reader ([`super::reader`]) into compact frames in scenario units
//! (the arena is [-pi, pi)^2, as in the live stream), downsampled to a bounded size.
//!
//! Pure: rows in, frames out. A recording cut by a killed process replays up to its last
//! complete row and frame (a torn end, or a last tick with fewer rows than the first, is
//! dropped and reported as `partial`); anything else that does not parse is an error naming
//! the file and the line (CSV) or row (Parquet).

use std::io::BufRead;
use std::path::Path;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::reader::{At, ReadError, Rows};
use super::schema::{self, kind, MetricsRow, PositionRow, TableSpec};

use crate::config::{ArenaConfig, StationConfig};
use crate::model::{FrameMetrics, Reference, RobotPose};
use crate::units::{ArenaMap, SCALE};

/// At most this many frames are returned (plus the last one).
pub(crate) const MAX_FRAMES: usize = 600;
/// At most this many points of the E / KL series are returned (plus the last one).
pub(crate) const MAX_SERIES: usize = 2000;
/// Frames are thinned further so that they hold at most about this many numbers.
pub(crate) const MAX_VALUES: usize = 1_000_000;

/// Why a recording cannot be replayed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error("{file}: {reason}")]
    Unreadable { file: &'static str, reason: String },
    #[error("{file} {at}: {reason}")]
    Corrupt {
        file: &'static str,
        at: At,
        reason: String,
    },
    #[error("the positions hold no complete frame yet")]
    Empty,
}

/// One recorded tick.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReplayFrame {
    pub tick: u64,
    pub t: f64,
    /// Virtual agents, `[x, y]` in scenario units.
    #[schema(value_type = Vec<Vec<f64>>)]
    pub agents: Vec<[f64; 2]>,
    /// Robots as estimated at that tick (heading 0 in recordings without `theta_rad`).
    pub robots: Vec<RobotPose>,
    pub references: Vec<Reference>,
    /// The tick's metrics (zero if metrics.csv has no row for it).
    pub metrics: FrameMetrics,
}

/// The E(t) and KL(t) series, downsampled.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReplaySeries {
    pub t: Vec<f64>,
    pub ebar_pct: Vec<f64>,
    pub kl: Vec<f64>,
}

/// A recording ready for the dashboard.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Replay {
    /// Frames in tick order: every `stride`-th recorded frame, and the last one.
    pub frames: Vec<ReplayFrame>,
    pub series: ReplaySeries,
    /// Complete frames in positions.csv.
    pub frames_recorded: usize,
    pub stride: usize,
    /// The station's tick rate when it was recorded (Hz), for real-time playback.
    pub tick_hz: f64,
    /// A cut-off last row or frame (a killed process) was left out.
    pub partial: bool,
}

/// Keeps every `every`-th item, doubling `every` whenever more than `cap` are kept, plus the
/// last item: bounded memory in one pass, evenly spaced output.
#[derive(Debug)]
struct Thinner<T> {
    cap: usize,
    every: usize,
    seen: usize,
    kept: Vec<T>,
    last: Option<T>,
}

impl<T> Thinner<T> {
    fn new(cap: usize) -> Self {
        Self {
            cap: cap.max(1),
            every: 1,
            seen: 0,
            kept: Vec::new(),
            last: None,
        }
    }

    fn push(&mut self, x: T) {
        if self.seen.is_multiple_of(self.every) {
            self.kept.push(x);
            self.last = None;
            if self.kept.len() > self.cap {
                self.every *= 2;
                let mut i = 0;
                self.kept.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
            }
        } else {
            self.last = Some(x);
        }
        self.seen += 1;
    }

    fn finish(mut self) -> (Vec<T>, usize) {
        self.kept.extend(self.last.take());
        (self.kept, self.every)
    }
}

fn round4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

/// A reader error in the replay's terms (`file` named statically for the API's 422).
fn replay_error(file: &'static str, e: ReadError) -> ReplayError {
    match e {
        ReadError::Io { reason, .. } => ReplayError::Unreadable { file, reason },
        ReadError::Row { at, reason, .. } => ReplayError::Corrupt { file, at, reason },
    }
}

/// A checked position row: a finite point in the plane.
fn checked(r: &PositionRow) -> Result<(f64, f64), String> {
    let y = r.y_m.ok_or("y_m is empty (not a 2-D recording)")?;
    if !(r.x_m.is_finite() && y.is_finite()) {
        return Err("position is not finite".into());
    }
    Ok((r.x_m, y))
}

/// Scenario units of a point in metres.
fn scenario(arena: &ArenaMap, x: f64, y: f64) -> [f64; 2] {
    let q = arena.to_core([x, y]);
    [round4(q[0] / SCALE), round4(q[1] / SCALE)]
}

impl ReplayFrame {
    fn add(&mut self, arena: &ArenaMap, r: &PositionRow) -> Result<(), String> {
        let (xm, ym) = checked(r)?;
        let [x, y] = scenario(arena, xm, ym);
        match r.kind.as_str() {
            kind::AGENT => self.agents.push([x, y]),
            kind::REFERENCE => self.references.push(Reference {
                id: r.index.to_string(),
                x,
                y,
            }),
            kind::ROBOT => self.robots.push(RobotPose {
                id: r.index.to_string(),
                x,
                y,
                theta: round4(r.theta_rad.unwrap_or(0.0)),
                observed: true,
            }),
            other => return Err(format!("unknown kind {other:?}")),
        }
        Ok(())
    }

    fn values(&self) -> usize {
        2 * self.agents.len() + 3 * self.robots.len() + 2 * self.references.len() + 5
    }
}

/// The columns the replay needs of the positions table.
pub(crate) const POSITION_COLUMNS: [&str; 6] = ["tick", "t", "kind", "index", "x_m", "y_m"];
/// The columns the replay needs of the metrics table.
pub(crate) const METRIC_COLUMNS: [&str; 5] = ["tick", "t", "l2_error_sq", "ebar_pct", "kl"];

/// Parses the positions into at most `max_frames` (+1) frames.
pub(crate) fn parse_positions<R: BufRead>(
    mut rows: Rows<PositionRow, R>,
    arena: &ArenaConfig,
    max_frames: usize,
) -> Result<(Vec<ReplayFrame>, usize, usize, bool), ReplayError> {
    let arena = ArenaMap::new(arena);
    let file = schema::POSITIONS.file(rows.format());
    let mut cur: Option<ReplayFrame> = None;
    let mut first: Option<(usize, usize)> = None; // agents, references of a complete frame
    let mut thin: Option<Thinner<ReplayFrame>> = None;
    let mut recorded = 0usize;
    let complete = |f: ReplayFrame, thin: &mut Option<Thinner<ReplayFrame>>| {
        let cap = max_frames.min((MAX_VALUES / f.values()).max(2));
        thin.get_or_insert_with(|| Thinner::new(cap)).push(f);
    };
    let corrupt =
        |rows: &Rows<PositionRow, R>, reason: String| replay_error(file, rows.error(reason));
    while let Some(row) = rows.next_row().map_err(|e| replay_error(file, e))? {
        if cur.as_ref().is_some_and(|c| c.tick != row.tick) {
            let done = cur.take().unwrap_or_default();
            if done.tick > row.tick {
                let why = format!("tick {} after tick {}", row.tick, done.tick);
                return Err(corrupt(&rows, why));
            }
            let shape = (done.agents.len(), done.references.len());
            if *first.get_or_insert(shape) != shape {
                let want = first.unwrap_or_default();
                let why = format!(
                    "tick {} has {} agents and {} references, the first tick had {} and {}",
                    done.tick, shape.0, shape.1, want.0, want.1
                );
                return Err(corrupt(&rows, why));
            }
            recorded += 1;
            complete(done, &mut thin);
        }
        let f = cur.get_or_insert_with(|| ReplayFrame {
            tick: row.tick,
            t: row.t,
            ..ReplayFrame::default()
        });
        f.add(&arena, &row).map_err(|e| corrupt(&rows, e))?;
    }
    let cut = rows.torn();
    let mut partial = cut;
    if let Some(last) = cur {
        // the last frame is complete only if it has the first frame's shape (or the file
        // ends cleanly with a single frame)
        let shape = (last.agents.len(), last.references.len());
        match first {
            Some(s) if s != shape => partial = true,
            None if cut => {}
            _ => {
                recorded += 1;
                complete(last, &mut thin);
            }
        }
    }
    let Some(thin) = thin else {
        return Err(ReplayError::Empty);
    };
    let (frames, stride) = thin.finish();
    Ok((frames, recorded, stride, partial))
}

/// Parses the metrics: the downsampled series, and each frame's metrics by tick. Returns
/// whether a torn end was dropped.
pub(crate) fn parse_metrics<R: BufRead>(
    mut rows: Rows<MetricsRow, R>,
    frames: &mut [ReplayFrame],
) -> Result<(ReplaySeries, bool), ReplayError> {
    let file = schema::METRICS.file(rows.format());
    let mut thin = Thinner::new(MAX_SERIES);
    let mut k = 0usize;
    while let Some(row) = rows.next_row().map_err(|e| replay_error(file, e))? {
        let m = FrameMetrics {
            l2_error_sq: row.l2_error_sq,
            ebar_pct: row.ebar_pct,
            kl: row.kl,
        };
        while k < frames.len() && frames[k].tick < row.tick {
            k += 1;
        }
        if let Some(fr) = frames.get_mut(k).filter(|fr| fr.tick == row.tick) {
            fr.metrics = m;
        }
        thin.push((row.t, m.ebar_pct, m.kl));
    }
    let (pts, _) = thin.finish();
    let mut s = ReplaySeries::default();
    for (t, e, kl) in pts {
        s.t.push(t);
        s.ebar_pct.push(e);
        s.kl.push(kl);
    }
    Ok((s, rows.torn()))
}

/// What a replay needs from a recording's `config.toml`.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedSetup {
    pub arena: ArenaConfig,
    /// The station's tick rate (Hz), for real-time playback.
    pub tick_hz: f64,
}

/// The arena and tick rate of a recording from its `config.toml` (the defaults where it says
/// nothing).
pub(crate) fn setup_of(config_toml: &str) -> Result<RecordedSetup, ReplayError> {
    let v: toml::Value = toml::from_str(config_toml).map_err(|e| ReplayError::Unreadable {
        file: "config.toml",
        reason: e.message().to_string(),
    })?;
    let get = |table: &str, k: &str, default: f64| -> Result<f64, ReplayError> {
        let Some(x) = v.get(table).and_then(|t| t.get(k)) else {
            return Ok(default);
        };
        x.as_float()
            .or_else(|| x.as_integer().map(|i| i as f64))
            .filter(|x| x.is_finite() && *x > 0.0)
            .ok_or_else(|| ReplayError::Unreadable {
                file: "config.toml",
                reason: format!("{table}.{k} is not a positive number"),
            })
    };
    let d = ArenaConfig::default();
    let arena = ArenaConfig {
        width_m: get("arena", "width_m", d.width_m)?,
        height_m: get("arena", "height_m", d.height_m)?,
        ..d
    };
    let tick_hz = get("station", "tick_hz", StationConfig::default().tick_hz)?;
    Ok(RecordedSetup { arena, tick_hz })
}

/// Opens table file `path` of `table` with the columns the replay needs.
fn open<T: serde::de::DeserializeOwned>(
    path: &Path,
    table: &TableSpec,
    required: &[&str],
) -> Result<Rows<T>, ReplayError> {
    let file = table.file(schema::RecordingFormat::of_path(path));
    Rows::open(path, required).map_err(|e| replay_error(file, e))
}

/// The replay of the positions and metrics table files at `positions` and `metrics` (each a
/// CSV or a Parquet file).
pub fn load(
    positions: &Path,
    metrics: &Path,
    setup: &RecordedSetup,
    max_frames: usize,
) -> Result<Replay, ReplayError> {
    build(
        open(positions, &schema::POSITIONS, &POSITION_COLUMNS)?,
        open(metrics, &schema::METRICS, &METRIC_COLUMNS)?,
        setup,
        max_frames,
    )
}

/// The whole replay from the two tables.
pub fn build<P: BufRead, M: BufRead>(
    positions: Rows<PositionRow, P>,
    metrics: Rows<MetricsRow, M>,
    setup: &RecordedSetup,
    max_frames: usize,
) -> Result<Replay, ReplayError> {
    let (mut frames, frames_recorded, stride, cut_p) =
        parse_positions(positions, &setup.arena, max_frames)?;
    let (series, cut_m) = parse_metrics(metrics, &mut frames)?;
    Ok(Replay {
        frames,
        series,
        frames_recorded,
        stride,
        tick_hz: setup.tick_hz,
        partial: cut_p || cut_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const POS_HEADER: &str = "tick,t,kind,index,x_m,y_m,theta_rad\n";
    const MET_HEADER: &str = "tick,t,l2_error_sq,ebar_pct,kl,min_robot_distance_m\n";

    /// The replay of CSV text.
    fn build_csv(
        p: &[u8],
        m: &[u8],
        setup: &RecordedSetup,
        max_frames: usize,
    ) -> Result<Replay, ReplayError> {
        let (pf, mf) = ("positions.csv", "metrics.csv");
        let p = Rows::new(p, pf, &POSITION_COLUMNS).map_err(|e| replay_error(pf, e))?;
        let m = Rows::new(m, mf, &METRIC_COLUMNS).map_err(|e| replay_error(mf, e))?;
        build(p, m, setup, max_frames)
    }

    fn arena() -> RecordedSetup {
        RecordedSetup {
            arena: ArenaConfig::default(),
            tick_hz: 20.0,
        }
    }

    /// `n` ticks of 2 agents, one reference and one robot.
    fn positions(n: u64) -> String {
        let mut s = POS_HEADER.to_string();
        for k in 0..n {
            let t = k as f64 * 0.01;
            s += &format!("{k},{t:.4},agent,0,0.500000,0.000000,\n");
            s += &format!("{k},{t:.4},agent,1,-1.000000,{:.6},\n", 0.001 * k as f64);
            s += &format!("{k},{t:.4},ref,7,0.000000,0.500000,\n");
            s += &format!("{k},{t:.4},robot,7,0.000000,0.400000,1.2500\n");
        }
        s
    }

    fn metrics(n: u64) -> String {
        let mut s = MET_HEADER.to_string();
        for k in 0..n {
            s += &format!(
                "{k},{:.4},{:.9e},{:.6},{:.9e},0.2\n",
                k as f64 * 0.01,
                1.0 / (k + 1) as f64,
                100.0 - k as f64,
                0.5 / (k + 1) as f64
            );
        }
        s
    }

    #[test]
    fn frames_are_in_scenario_units_with_metrics() {
        let r = build_csv(
            positions(5).as_bytes(),
            metrics(5).as_bytes(),
            &arena(),
            MAX_FRAMES,
        )
        .unwrap();
        assert_eq!(r.frames.len(), 5);
        assert_eq!((r.frames_recorded, r.stride, r.partial), (5, 1, false));
        let f = &r.frames[3];
        assert_eq!(f.tick, 3);
        // 2 m arena: 0.5 m is pi / 2 scenario units, -1 m is -pi
        assert_eq!(f.agents[0], [round4(std::f64::consts::FRAC_PI_2), 0.0]);
        assert_eq!(f.agents[1][0], round4(-std::f64::consts::PI));
        assert_eq!(f.references[0].id, "7");
        assert_eq!(f.robots[0].id, "7");
        assert!((f.robots[0].theta - 1.25).abs() < 1e-9);
        assert!((f.robots[0].y - round4(0.4 * std::f64::consts::PI)).abs() < 1e-9);
        assert_eq!(f.metrics.ebar_pct, 97.0);
        assert_eq!(r.series.t.len(), 5);
        assert_eq!(r.series.ebar_pct[4], 96.0);
    }

    #[test]
    fn long_recordings_are_thinned_evenly_keeping_the_last_frame() {
        let r = build_csv(
            positions(1001).as_bytes(),
            metrics(1001).as_bytes(),
            &arena(),
            100,
        )
        .unwrap();
        assert_eq!(r.frames_recorded, 1001);
        assert!(
            r.frames.len() <= 101 && r.frames.len() > 50,
            "{}",
            r.frames.len()
        );
        assert_eq!(r.stride, 16);
        for w in r.frames.windows(2).take(r.frames.len() - 2) {
            assert_eq!(w[1].tick - w[0].tick, 16);
        }
        assert_eq!(r.frames.last().unwrap().tick, 1000);
        assert_eq!(r.frames.last().unwrap().metrics.ebar_pct, -900.0);
        assert!(r.frames.iter().all(|f| f.agents.len() == 2));
    }

    #[test]
    fn a_recording_cut_mid_row_replays_to_its_last_complete_frame() {
        let full = positions(4);
        // cut inside the last tick's third row: tick 3 is incomplete, the line half written
        let cut_at = full.rfind("ref,7").unwrap() + 3;
        let m = metrics(4);
        let m_cut = &m[..m.len() - 5];
        let r = build_csv(&full.as_bytes()[..cut_at], m_cut.as_bytes(), &arena(), 600).unwrap();
        assert!(r.partial);
        assert_eq!(r.frames.len(), 3);
        assert_eq!(r.frames.last().unwrap().tick, 2);
        assert_eq!(r.series.t.len(), 3);
        // cut exactly after a full line of an incomplete last tick
        let cut_at = full.rfind("3,0.0300,ref").unwrap();
        let r = build_csv(&full.as_bytes()[..cut_at], m.as_bytes(), &arena(), 600).unwrap();
        assert!(r.partial);
        assert_eq!(r.frames.last().unwrap().tick, 2);
    }

    #[test]
    fn corrupt_or_empty_recordings_are_errors_naming_file_and_line() {
        let p = positions(3).replace("1,0.0100,agent,1,-1.000000", "1,0.0100,agent,1,abc");
        let e = build_csv(p.as_bytes(), metrics(3).as_bytes(), &arena(), 600).unwrap_err();
        assert!(
            matches!(&e, ReplayError::Corrupt { file: "positions.csv", at: At::Line(7), reason } if reason.contains("x_m")),
            "{e}"
        );
        let e = build_csv(
            "tick,t,agent,x0,x1\n0,0,1,2,3\n".as_bytes(),
            "".as_bytes(),
            &arena(),
            600,
        )
        .unwrap_err();
        assert!(e.to_string().contains("header"), "{e}");
        let e = build_csv(POS_HEADER.as_bytes(), metrics(1).as_bytes(), &arena(), 600).unwrap_err();
        assert_eq!(e, ReplayError::Empty);
        let e = build_csv("".as_bytes(), "".as_bytes(), &arena(), 600).unwrap_err();
        assert!(matches!(
            e,
            ReplayError::Unreadable {
                file: "positions.csv",
                ..
            }
        ));
        let p = positions(3).replace("2,0.0200,robot", "2,0.0200,ghost");
        let e = build_csv(p.as_bytes(), metrics(3).as_bytes(), &arena(), 600).unwrap_err();
        assert!(e.to_string().contains("unknown kind"), "{e}");
        let m = metrics(3).replace("\n1,", "\nx,");
        let e = build_csv(positions(3).as_bytes(), m.as_bytes(), &arena(), 600).unwrap_err();
        assert!(
            matches!(
                e,
                ReplayError::Corrupt {
                    file: "metrics.csv",
                    at: At::Line(3),
                    ..
                }
            ),
            "{e}"
        );
        // ticks going backwards
        let p = format!("{}0,0.0,agent,0,0,0,\n", positions(2));
        let e = build_csv(p.as_bytes(), metrics(2).as_bytes(), &arena(), 600).unwrap_err();
        assert!(e.to_string().contains("after tick"), "{e}");
    }

    #[test]
    fn recordings_without_theta_and_arena_from_config() {
        let p = "tick,t,kind,index,x_m,y_m\n0,0.0,agent,0,1.0,0.0\n0,0.0,robot,2,0.0,0.0\n";
        let a =
            setup_of("[arena]\nwidth_m = 4.0\nheight_m = 2\n[station]\ntick_hz = 10.0\n").unwrap();
        assert_eq!(a.tick_hz, 10.0);
        let r = build_csv(p.as_bytes(), MET_HEADER.as_bytes(), &a, 600).unwrap();
        assert_eq!(r.frames.len(), 1);
        assert_eq!(
            r.frames[0].agents[0],
            [round4(std::f64::consts::FRAC_PI_2), 0.0]
        );
        assert_eq!(r.frames[0].robots[0].theta, 0.0);
        let d = setup_of("name = \"x\"\n").unwrap();
        assert_eq!((d.arena, d.tick_hz), (ArenaConfig::default(), 20.0));
        let e = setup_of("[arena]\nwidth_m = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("arena.width_m"), "{e}");
        assert!(setup_of("not toml [").is_err());
    }

    #[test]
    fn thinner_keeps_evenly_spaced_items_and_the_last() {
        let mut t = Thinner::new(4);
        (0..10).for_each(|i| t.push(i));
        let (v, every) = t.finish();
        assert_eq!((v, every), (vec![0, 4, 8, 9], 4));
        let mut t = Thinner::new(4);
        (0..9).for_each(|i| t.push(i));
        assert_eq!(t.finish().0, vec![0, 4, 8]);
    }
}
