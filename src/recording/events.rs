//! The events of `events.jsonl` and `links.jsonl`: one [`Event`] variant per kind, its
//! fields the line's `detail`.
//!
//! A line is `{"tick":…,"event":"<kind>","detail":{…}}`: `tick`, `event` and `detail` in that
//! order, the keys inside `detail` in alphabetical order at every level (the detail passes
//! through a `serde_json::Value`, whose maps are sorted), so a lockstep run writes the same
//! bytes every time. [`Event::deterministic`] says which file an event goes to.

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::Value;

use crate::config::StallPolicy;
use crate::continuum::{DesiredSpec, Law};
use crate::model::ParamsPatch;

/// One line of `events.jsonl` / `links.jsonl`: the tick it happened at and the event.
#[derive(Debug, Clone, PartialEq)]
pub struct EventLine {
    pub tick: u64,
    pub event: Event,
}

/// An event kind with its detail (`"event"` is the kind in snake case, `"detail"` the fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", content = "detail", rename_all = "snake_case")]
pub enum Event {
    /// The trial began with these configured robots for at most `ticks` ticks.
    Start {
        name: String,
        robots: Vec<u16>,
        ticks: u64,
    },
    /// Robots held from an earlier trial (or the e-stop): they get only `stop`.
    RobotsHeld { robots: Vec<u16> },
    /// The robots connected when the trial began.
    RobotsAtStart { connected: Vec<u16> },
    /// The trial ended in a state other than `failed`.
    Stop(TrialEnd),
    /// The trial failed.
    Failed(TrialEnd),
    /// The station was told to shut down (`signal`) while the trial ran.
    Interrupted { signal: String },
    /// The safety layer fell back this tick.
    SafetyStop(SafetyStop),
    /// The operator paused the trial.
    Pause {},
    /// The operator resumed the paused trial.
    Resume {},
    /// The operator stopped one robot; it is held until resumed.
    RobotStopped { robot: u16 },
    /// The operator let a held robot drive again.
    RobotResumed { robot: u16 },
    /// A robot left the swarm (its reference goes on as a virtual agent).
    RobotLost { robot: u16, connected: bool },
    /// A robot rejoined the swarm.
    RobotFound { robot: u16, connected: bool },
    /// A connected robot the camera has not seen for `unseen_ms`.
    RobotUnobserved {
        robot: u16,
        unseen_ms: f64,
        timeout_ms: u64,
        policy: StallPolicy,
        robots_stopped: Vec<u16>,
    },
    /// An unobserved robot seen again.
    RobotObserved { robot: u16, unobserved_ms: f64 },
    /// A robot's link authenticated.
    RobotConnected {
        robot: u16,
        conn: u64,
        firmware: String,
    },
    /// A new connection of `robot` replaced connection `old`.
    RobotReplaced { robot: u16, old: u64, new: u64 },
    /// A robot reported a geometry (or wheel limit) other than the configured one.
    RobotGeometryMismatch {
        robot: u16,
        wheel_radius_m: f32,
        axle_length_m: f32,
        max_wheel_speed_rad_s: f32,
    },
    /// A robot's connection closed.
    RobotDisconnected {
        robot: u16,
        conn: u64,
        reason: String,
    },
    /// A connection was refused.
    RobotRejected { robot: Option<u16>, reason: String },
    /// A protocol line was rejected (the first 20 of a trial).
    RxError { robot: Option<u16>, error: String },
    /// Control parameters changed: the patch and the values in force after it.
    SetParams {
        #[serde(default)]
        patch: ParamsPatch,
        kp: f64,
        law: Law,
        speed_limit: Option<f64>,
        bandwidth: f64,
    },
    /// The desired density was replaced.
    SetDesired { desired: DesiredSpec },
    /// The e-stop stopped `robots_stopped` connected robots and ends the trial.
    Estop { robots_stopped: usize },
    /// Who sent the e-stop.
    EstopSender { peer: Option<String> },
    /// The operator reset the e-stop latch.
    EstopReset {},
    /// The camera delivered no frame for `waited_ms`.
    CameraStall {
        waited_ms: f64,
        timeout_ms: u64,
        policy: StallPolicy,
        robots_stopped: Vec<u16>,
    },
    /// Frames arrive again after a stall of `stalled_ms`.
    CameraRecovered { stalled_ms: f64 },
    /// A write to `file` failed; the recording stops.
    RecordingFailed { file: String, error: String },
    /// A kind this station does not write (or a detail it cannot read), kept as read.
    #[serde(skip)]
    Other { event: String, detail: Value },
}

/// The detail of `stop` and `failed`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialEnd {
    /// The end state (`completed`, `stopped`, `estopped`, `failed`, `interrupted`).
    pub state: String,
    pub ebar_pct: f64,
    pub error: Option<String>,
}

/// The detail of `safety_stop`: the QP's `outcome` and the robots it stopped, or
/// `outcome: "input_error"` with the `error` when the inputs were unusable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafetyStop {
    pub outcome: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped: Option<Vec<StoppedRobot>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// A robot the safety layer stopped, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoppedRobot {
    pub robot: u16,
    pub why: StopWhy,
}

/// Why the safety layer stopped a robot (`"reason"` names the case).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum StopWhy {
    Inactive,
    /// Its B point was `distance_b_m` from the B point of the robot in slot `other_slot`.
    TooClose {
        other_slot: usize,
        distance_b_m: f64,
    },
    /// Its B point `b_m` was outside the arena.
    OutsideArena {
        b_m: [f64; 2],
    },
    /// The QP failed (`failure`, its debug name).
    SolverFailed {
        failure: String,
    },
}

impl Event {
    /// Whether the event belongs to the repeatable record (`events.jsonl`); connection
    /// events depend on the wall clock and go to `links.jsonl`.
    pub fn deterministic(&self) -> bool {
        !matches!(
            self,
            Event::RobotsAtStart { .. }
                | Event::RobotConnected { .. }
                | Event::RobotReplaced { .. }
                | Event::RobotGeometryMismatch { .. }
                | Event::RobotDisconnected { .. }
                | Event::RobotRejected { .. }
                | Event::RxError { .. }
                | Event::EstopSender { .. }
        )
    }

    /// The kind (the line's `event`) and the detail.
    pub fn parts(&self) -> Result<(String, Value), serde_json::Error> {
        if let Event::Other { event, detail } = self {
            return Ok((event.clone(), detail.clone()));
        }
        let Value::Object(mut m) = serde_json::to_value(self)? else {
            return Err(serde_json::Error::custom("an event is a JSON object"));
        };
        let kind = match m.remove("event") {
            Some(Value::String(s)) => s,
            _ => return Err(serde_json::Error::custom("an event has a kind")),
        };
        Ok((kind, m.remove("detail").unwrap_or(Value::Null)))
    }

    /// The kind (the line's `event`).
    pub fn kind(&self) -> String {
        self.parts().map(|(k, _)| k).unwrap_or_default()
    }

    /// The event of kind `event` with `detail`; [`Event::Other`] when the kind is not one of
    /// these or its detail does not fit.
    pub fn from_parts(event: String, detail: Value) -> Self {
        let line = serde_json::json!({ "event": event, "detail": detail });
        match Event::deserialize(&line) {
            Ok(e) => e,
            Err(_) => Event::Other { event, detail },
        }
    }
}

/// A line as it is on disk.
#[derive(Serialize, Deserialize)]
struct RawLine {
    tick: u64,
    event: String,
    #[serde(default)]
    detail: Value,
}

impl Serialize for EventLine {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (event, detail) = self.event.parts().map_err(serde::ser::Error::custom)?;
        RawLine {
            tick: self.tick,
            event,
            detail,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for EventLine {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = RawLine::deserialize(d)?;
        Ok(EventLine {
            tick: raw.tick,
            event: Event::from_parts(raw.event, raw.detail),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::{read_events, Layout, RecordingFormat, RecordingWriter};

    /// One event of every kind.
    fn every_kind() -> Vec<Event> {
        let mut all = trial_kinds();
        all.extend(robot_kinds());
        all.extend(operator_and_camera_kinds());
        all
    }

    /// The trial's own events, one of each kind.
    fn trial_kinds() -> Vec<Event> {
        let end = TrialEnd {
            state: "completed".into(),
            ebar_pct: 12.5,
            error: None,
        };
        let why = [
            StopWhy::Inactive,
            StopWhy::TooClose {
                other_slot: 1,
                distance_b_m: 0.05,
            },
            StopWhy::OutsideArena { b_m: [1.5, -0.25] },
            StopWhy::SolverFailed {
                failure: "Infeasible".into(),
            },
        ];
        let stopped = why
            .into_iter()
            .map(|why| StoppedRobot { robot: 3, why })
            .collect();
        vec![
            Event::Start {
                name: "t".into(),
                robots: vec![1, 2],
                ticks: 40,
            },
            Event::RobotsHeld { robots: vec![2] },
            Event::RobotsAtStart { connected: vec![1] },
            Event::Stop(end.clone()),
            Event::Failed(TrialEnd {
                state: "failed".into(),
                error: Some("lost".into()),
                ..end
            }),
            Event::Interrupted {
                signal: "SIGTERM".into(),
            },
            Event::SafetyStop(SafetyStop {
                outcome: "Degraded".into(),
                stopped: Some(stopped),
                error: None,
            }),
            Event::SafetyStop(SafetyStop {
                outcome: "input_error".into(),
                stopped: None,
                error: Some("non-finite pose".into()),
            }),
            Event::Pause {},
            Event::Resume {},
        ]
    }

    /// The robots' and the links' events, one of each kind.
    fn robot_kinds() -> Vec<Event> {
        vec![
            Event::RobotStopped { robot: 2 },
            Event::RobotResumed { robot: 2 },
            Event::RobotLost {
                robot: 2,
                connected: false,
            },
            Event::RobotFound {
                robot: 2,
                connected: true,
            },
            Event::RobotUnobserved {
                robot: 1,
                unseen_ms: 251.5,
                timeout_ms: 250,
                policy: StallPolicy::StopAndPause,
                robots_stopped: vec![1, 2],
            },
            Event::RobotObserved {
                robot: 1,
                unobserved_ms: 300.0,
            },
            Event::RobotConnected {
                robot: 1,
                conn: 7,
                firmware: "fw 1".into(),
            },
            Event::RobotReplaced {
                robot: 1,
                old: 7,
                new: 8,
            },
            Event::RobotGeometryMismatch {
                robot: 1,
                wheel_radius_m: 0.02,
                axle_length_m: 0.1,
                max_wheel_speed_rad_s: 30.0,
            },
            Event::RobotDisconnected {
                robot: 1,
                conn: 8,
                reason: "connection closed".into(),
            },
            Event::RobotRejected {
                robot: None,
                reason: "UnknownRobot".into(),
            },
            Event::RxError {
                robot: Some(1),
                error: "bad line".into(),
            },
        ]
    }

    /// The operator's, the camera's and the recorder's events, one of each kind (and one
    /// of a kind this station does not write).
    fn operator_and_camera_kinds() -> Vec<Event> {
        let desired: DesiredSpec = serde_json::from_value(serde_json::json!(
            {"modes": [{"mean": [1.0, 0.0], "kappa": [2.0, 2.0]}]}))
        .unwrap();
        vec![
            Event::SetParams {
                patch: ParamsPatch {
                    kp: Some(3.5),
                    speed_limit: Some(None),
                    ..ParamsPatch::default()
                },
                kp: 3.5,
                law: Law::Paper,
                speed_limit: None,
                bandwidth: 0.4,
            },
            Event::SetDesired { desired },
            Event::Estop { robots_stopped: 4 },
            Event::EstopSender {
                peer: Some("127.0.0.1".into()),
            },
            Event::EstopReset {},
            Event::CameraStall {
                waited_ms: 250.3,
                timeout_ms: 250,
                policy: StallPolicy::ContinueVirtual,
                robots_stopped: vec![1, 2, 3],
            },
            Event::CameraRecovered { stalled_ms: 612.5 },
            Event::RecordingFailed {
                file: "metrics.csv".into(),
                error: "No space left on device".into(),
            },
            Event::Other {
                event: "from_elsewhere".into(),
                detail: serde_json::json!({"b": [1, 2.5], "a": null}),
            },
        ]
    }

    #[test]
    fn every_kind_is_written_to_its_log_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let events = every_kind();
        let mut w =
            RecordingWriter::create(dir.path(), "", Layout::Station, RecordingFormat::Csv).unwrap();
        let lines: Vec<EventLine> = events
            .into_iter()
            .enumerate()
            .map(|(i, event)| EventLine {
                tick: i as u64,
                event,
            })
            .collect();
        for l in &lines {
            w.event(l).unwrap();
        }
        w.flush().unwrap();
        let (det, torn) = read_events(&dir.path().join("events.jsonl")).unwrap();
        assert!(!torn);
        let (links, _) = read_events(&dir.path().join("links.jsonl")).unwrap();
        let (want_det, want_links): (Vec<_>, Vec<_>) =
            lines.iter().cloned().partition(|l| l.event.deterministic());
        assert_eq!(det, want_det);
        assert_eq!(links, want_links);
        for l in &lines {
            let (kind, _) = l.event.parts().unwrap();
            assert_eq!(l.event.kind(), kind);
            assert!(!kind.is_empty());
        }
    }

    #[test]
    fn a_line_is_tick_event_detail_with_the_detail_keys_sorted() {
        let l = EventLine {
            tick: 41,
            event: Event::Stop(TrialEnd {
                state: "estopped".into(),
                ebar_pct: 17.5,
                error: None,
            }),
        };
        assert_eq!(
            serde_json::to_string(&l).unwrap(),
            r#"{"tick":41,"event":"stop","detail":{"ebar_pct":17.5,"error":null,"state":"estopped"}}"#
        );
        let l = EventLine {
            tick: 0,
            event: Event::Pause {},
        };
        assert_eq!(
            serde_json::to_string(&l).unwrap(),
            r#"{"tick":0,"event":"pause","detail":{}}"#
        );
    }

    #[test]
    fn an_unknown_kind_or_detail_is_kept_as_read() {
        for text in [
            r#"{"tick":3,"event":"gone_kind","detail":{"x":1}}"#,
            r#"{"tick":3,"event":"start","detail":{"name":7}}"#,
        ] {
            let l: EventLine = serde_json::from_str(text).unwrap();
            assert!(matches!(l.event, Event::Other { .. }), "{l:?}");
            assert_eq!(serde_json::to_string(&l).unwrap(), text);
        }
        let l: EventLine = serde_json::from_str(r#"{"tick":0,"event":"start"}"#).unwrap();
        assert_eq!(l.event.kind(), "start");
    }
}
