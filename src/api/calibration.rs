//! `POST /api/v1/robots/{id}/calibrate`: the motor calibration of one robot as a job (202 with
//! the job at once; `GET /api/v1/jobs/{job}` follows it; the routine takes about
//! 2 x pulses x (duration + settle)), and the mapping of its failures to problem JSON.

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::Json;

use super::error::{ApiError, Problem};
use super::handle::StationError;
use super::jobs::Job;
use super::state::{parse_json, AppState};
use crate::station::calibration::{CalibrationError, CalibrationPlan};

/// What a calibration failure is for a client: 404 unknown robot, 409 a trial runs / another
/// calibration runs / not connected, 422 a bad plan, 502 the robot or the camera failed the
/// routine (timeouts, refusals, a fit that does not hold), 500 (logged) a file not written.
pub(crate) fn calibration_error(e: CalibrationError) -> StationError {
    use CalibrationError as C;
    match e {
        C::UnknownRobot(id) => StationError::NotFound {
            what: "robot",
            id: id.to_string(),
        },
        C::TrialRunning(_) | C::Refused(_) | C::Busy(_) | C::NotConnected(_) => {
            StationError::Conflict(e.to_string())
        }
        C::BadPlan { field, reason } => StationError::invalid(field, reason),
        C::Mailbox(m) => StationError::Unavailable(m),
        C::Io { .. } => StationError::Internal(e.to_string()),
        other => StationError::Failed(other.to_string()),
    }
}

#[utoipa::path(post, path = "/api/v1/robots/{id}/calibrate", params(("id" = String, Path)),
    request_body(content = CalibrationPlan, description = "optional; the defaults when empty"),
    responses(
        (status = 202, body = super::jobs::Job, description = "the calibration runs as this job (`Location: /api/v1/jobs/<job>`); when done its result has the fit (trim_us, gain, residuals per wheel), the spins, the robot's calibration_stored answer and the saved file (`calibration/robot-<id>-<stamp>.json` under the data root); a failure during the routine is the job's `error` (502 for the robot or the camera)"),
        (status = 404, body = Problem), (status = 409, body = Problem, description = "a trial runs, the e-stop is latched, the robot is held, another calibration runs, or the robot is not connected"),
        (status = 422, body = Problem)))]
pub(crate) async fn calibrate_robot(
    State(s): State<AppState>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<(StatusCode, [(header::HeaderName, String); 1], Json<Job>), ApiError> {
    let plan: CalibrationPlan = if body.iter().all(u8::is_ascii_whitespace) {
        CalibrationPlan::default()
    } else {
        parse_json(&body)?
    };
    let job = s.station.start_calibration(&id, plan).await?;
    let location = format!("/api/v1/jobs/{}", job.job);
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(job),
    ))
}
