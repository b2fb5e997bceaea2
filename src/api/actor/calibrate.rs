//! Motor calibration through [`ActorStation`]: run at once (`calibrate_now`) or as a job
//! (`calibration_job`: the checks that can be made at once are made, then the routine runs
//! on a task and its outcome lands in the job). Results and errors name files relative to
//! the data root, never by the server's absolute path.

use super::checks::robot_id;
use super::{internal, now_ms, ActorStation};
use crate::api::handle::StationError;
use crate::api::jobs::Job;
use crate::station::calibration::{CalibrateMotors, CalibrationPlan, MayCalibrate};

impl ActorStation {
    /// `text` with the data root's absolute path replaced by `<data_root>`.
    fn relative(&self, text: &str) -> String {
        let root =
            std::fs::canonicalize(&self.data_root).unwrap_or_else(|_| self.data_root.clone());
        let mut out = text.replace(&format!("{}/", root.display()), "");
        out = out.replace(&format!("{}/", self.data_root.display()), "");
        out
    }

    /// Runs the calibration and answers its result as JSON.
    pub(super) async fn calibrate_now(
        &self,
        id: &str,
        plan: CalibrationPlan,
    ) -> Result<serde_json::Value, StationError> {
        let robot_id = robot_id(id)?;
        // no reply timeout: the routine takes as long as its plan
        let msg = CalibrateMotors { robot_id, plan };
        let r = self
            .trial
            .send(msg)
            .await
            .map_err(|e| StationError::Unavailable(format!("station: {e}")))?
            .map_err(crate::api::calibration::calibration_error)
            .map_err(|e| match e {
                StationError::Failed(m) => StationError::Failed(self.relative(&m)),
                StationError::Internal(m) => StationError::Internal(self.relative(&m)),
                other => other,
            })?;
        let mut v = serde_json::to_value(&r).map_err(internal)?;
        if let Some(f) = v.get_mut("file") {
            let rel = self.relative(f.as_str().unwrap_or(""));
            *f = rel.into();
        }
        Ok(v)
    }

    /// Checks the request, then calibrates on a task; answers the running job.
    pub(super) async fn calibration_job(
        &self,
        id: &str,
        plan: CalibrationPlan,
    ) -> Result<Job, StationError> {
        let robot = robot_id(id)?;
        plan.validate()
            .map_err(crate::api::calibration::calibration_error)?;
        // the supervisor's own checks (trial, e-stop latch, hold, connection), made now so a
        // refused calibration is refused here and no job starts
        self.trial
            .send(MayCalibrate(robot))
            .await
            .map_err(|e| StationError::Unavailable(format!("station: {e}")))?
            .map_err(crate::api::calibration::calibration_error)?;
        if let Some(j) = self.jobs.running("calibration") {
            return Err(StationError::Conflict(format!(
                "robot {} is being calibrated (job {})",
                j.robot, j.job
            )));
        }
        let pulses = plan.pulses_us.len() as f64;
        let expected_s = 2.0 * pulses * f64::from(plan.duration_ms + plan.settle_ms) / 1000.0;
        let job = self.jobs.start("calibration", id, expected_s, now_ms());
        let me = self.clone();
        let (jid, rid) = (job.job.clone(), id.to_string());
        tokio::spawn(async move {
            let outcome = me.calibrate_now(&rid, plan).await;
            if let Err(e) = &outcome {
                tracing::warn!(job = %jid, error = %e, "calibration job failed");
            }
            me.jobs.finish(&jid, outcome);
        });
        Ok(job)
    }
}
