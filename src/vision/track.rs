//! Region-of-interest tracking: plans where to look for each robot marker in the next frame.
//!
//! After a full-frame detection has seen every configured robot, the next frames are searched
//! only in square regions around each robot's last marker centre (a robot at 20 fps moves a few
//! pixels per frame). Any robot not found there, or every `full_every` frames, triggers a
//! full-frame detection on the same frame, so tracking never loses a robot for longer than a
//! frame's second detection pass.

use crate::vision::detect::MarkerDetection;
use opencv::core::Rect;

/// Where to search in the next frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RoiTracker {
    roi_px: i32,
    full_every: u32,
    robot_ids: Vec<i32>,
    last: Vec<(i32, [f64; 2])>,
    since_full: u32,
}

impl RoiTracker {
    /// Tracker for `robot_ids` with square regions of `roi_px` pixels (0 disables tracking),
    /// and a full-frame detection at least every `full_every` frames.
    pub fn new(robot_ids: Vec<i32>, roi_px: u32, full_every: u32) -> Self {
        Self {
            roi_px: roi_px as i32,
            full_every: full_every.max(1),
            robot_ids,
            last: Vec::new(),
            since_full: u32::MAX,
        }
    }

    /// Regions for the next frame, or `None` when a full-frame detection is due.
    pub fn plan(&self) -> Option<Vec<Rect>> {
        if self.roi_px <= 0 || self.robot_ids.is_empty() || self.since_full >= self.full_every - 1 {
            return None;
        }
        if !self
            .robot_ids
            .iter()
            .all(|id| self.last.iter().any(|(l, _)| l == id))
        {
            return None;
        }
        let half = self.roi_px / 2;
        Some(
            self.last
                .iter()
                .map(|(_, c)| {
                    Rect::new(
                        c[0].round() as i32 - half,
                        c[1].round() as i32 - half,
                        self.roi_px,
                        self.roi_px,
                    )
                })
                .collect(),
        )
    }

    /// Whether `dets` contains every tracked robot.
    pub fn complete(&self, dets: &[MarkerDetection]) -> bool {
        self.robot_ids
            .iter()
            .all(|id| dets.iter().any(|d| d.id == *id))
    }

    /// Records this frame's detections (`full` = from a full-frame detection).
    pub fn update(&mut self, dets: &[MarkerDetection], full: bool) {
        self.last = dets
            .iter()
            .filter(|d| self.robot_ids.contains(&d.id))
            .map(|d| (d.id, d.centre()))
            .collect();
        self.since_full = if full {
            0
        } else {
            self.since_full.saturating_add(1)
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(id: i32, x: f64, y: f64) -> MarkerDetection {
        MarkerDetection {
            id,
            corners: [
                [x - 10.0, y - 10.0],
                [x + 10.0, y - 10.0],
                [x + 10.0, y + 10.0],
                [x - 10.0, y + 10.0],
            ],
        }
    }

    #[test]
    fn plans_regions_after_a_complete_full_detection() {
        let mut t = RoiTracker::new(vec![0, 1], 100, 3);
        assert_eq!(t.plan(), None, "nothing seen yet");
        t.update(&[det(0, 200.0, 300.0)], true);
        assert_eq!(t.plan(), None, "robot 1 missing");
        t.update(
            &[
                det(0, 200.0, 300.0),
                det(1, 500.0, 400.0),
                det(40, 10.0, 10.0),
            ],
            true,
        );
        let p = t.plan().unwrap();
        assert_eq!(
            p,
            vec![Rect::new(150, 250, 100, 100), Rect::new(450, 350, 100, 100)]
        );
        assert!(t.complete(&[det(1, 0.0, 0.0), det(0, 0.0, 0.0)]));
        t.update(&[det(0, 201.0, 300.0), det(1, 500.0, 401.0)], false);
        assert!(t.plan().is_some());
        t.update(&[det(0, 202.0, 300.0), det(1, 500.0, 402.0)], false);
        assert_eq!(t.plan(), None, "full detection due every 3 frames");
        assert_eq!(RoiTracker::new(vec![0], 0, 3).plan(), None, "disabled");
    }
}
