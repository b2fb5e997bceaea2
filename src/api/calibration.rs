//! `POST /api/v1/robots/{id}/calibrate`: the motor calibration of one robot, synchronous (the
//! answer comes when the routine is done, about 2 x pulses x (duration + settle)), and the
//! mapping of its failures to problem JSON.

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::Json;

use super::error::{ApiError, Problem};
use super::handle::StationError;
use super::routes::{parse_json, AppState};
use crate::station::calibration::{CalibrationError, CalibrationPlan};

/// What a calibration failure is for a client: 404 unknown robot, 409 a trial runs / another
/// calibration runs / not connected, 422 a bad plan, 502 the robot or the camera failed the
/// routine (timeouts, refusals, a fit that does not hold), 500 (logged) a file not written.
pub fn calibration_error(e: CalibrationError) -> StationError {
    use CalibrationError as C;
    match e {
        C::UnknownRobot(id) => StationError::NotFound {
            what: "robot",
            id: id.to_string(),
        },
        C::TrialRunning(_) | C::Busy(_) | C::NotConnected(_) => {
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
        (status = 200, description = "the fit (trim_us, gain, residuals per wheel), the spins, the robot's calibration_stored answer and the saved file (`<data_root>/calibration/robot-<id>-<stamp>.json`)"),
        (status = 404, body = Problem), (status = 409, body = Problem),
        (status = 422, body = Problem), (status = 502, body = Problem)))]
pub async fn calibrate_robot(
    State(s): State<AppState>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let plan: CalibrationPlan = if body.iter().all(u8::is_ascii_whitespace) {
        CalibrationPlan::default()
    } else {
        parse_json(&body)?
    };
    Ok(Json(s.station.calibrate_motors(&id, plan).await?))
}
