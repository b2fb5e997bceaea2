//! Recordings as an operator handles them: delete one (`DELETE /trials/{id}`), annotate it
//! (`PUT /trials/{id}/annotation`, kept as `annotation.json` beside the recording), download
//! all of it as one zip (`GET /trials/{id}/archive.zip`), and compare trials side by side
//! (`GET /compare?ids=a,b`: the E and KL series from each recording's metrics table, CSV or
//! Parquet, downsampled, and a table of summary figures computed from the same series).

pub use super::types::{Annotation, CompareEntry, CompareSummary, Comparison, Series};
use std::io::{BufRead, Write};
use std::path::Path;

use axum::body::Bytes;
use axum::extract::{Path as UrlPath, RawQuery, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::error::{ApiError, Problem};
use super::handle::{downloadable, StationError};
use super::state::{parse_object, AppState};
use crate::recording::schema::{self, MetricsRow};
use crate::recording::Rows;

/// Longest note.
pub(crate) const MAX_NOTE: usize = 4096;
/// Most tags, and the longest tag.
pub(crate) const MAX_TAGS: usize = 32;
pub(crate) const MAX_TAG: usize = 64;
/// Trials in one comparison.
pub(crate) const MAX_COMPARE: usize = 8;
/// Points per series in a comparison.
pub(crate) const MAX_POINTS: usize = 1000;
/// Largest recording served as one zip (bytes before compression).
pub(crate) const MAX_ARCHIVE: u64 = 512 * 1024 * 1024;

impl Annotation {
    pub fn check(&self) -> Result<(), StationError> {
        if self.note.chars().count() > MAX_NOTE {
            return Err(StationError::invalid(
                "note",
                format!("at most {MAX_NOTE} characters"),
            ));
        }
        if self.tags.len() > MAX_TAGS {
            return Err(StationError::invalid(
                "tags",
                format!("at most {MAX_TAGS} tags"),
            ));
        }
        for (i, t) in self.tags.iter().enumerate() {
            if t.is_empty() || t.chars().count() > MAX_TAG || t.chars().any(char::is_control) {
                return Err(StationError::invalid(
                    format!("tags[{i}]"),
                    format!("1..={MAX_TAG} printable characters"),
                ));
            }
        }
        Ok(())
    }

    /// The annotation of the recording in `dir` (empty if none).
    pub fn read(dir: &Path) -> Self {
        std::fs::read_to_string(dir.join("annotation.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }
}

/// The comparison's series and figures of the metrics table of the recording in `dir`.
pub fn series_in(dir: &Path) -> Result<(Series, CompareSummary), String> {
    let (path, _) = schema::METRICS
        .find(dir)
        .ok_or("the recording has no metrics table")?;
    let rows = Rows::open(&path, &["t", "ebar_pct", "kl"]).map_err(|e| e.to_string())?;
    series(rows)
}

/// Reads `t`, `ebar_pct` and `kl` of a metrics table, and the summary figures over all rows;
/// a torn end is dropped.
pub fn series<R: BufRead>(
    mut rows: Rows<MetricsRow, R>,
) -> Result<(Series, CompareSummary), String> {
    let mut all = Series::default();
    while let Some(r) = rows.next_row().map_err(|e| e.to_string())? {
        all.t.push(r.t);
        all.ebar_pct.push(r.ebar_pct);
        all.kl.push(r.kl);
    }
    let n = all.t.len();
    let summary = CompareSummary {
        final_ebar_pct: all.ebar_pct.last().copied().unwrap_or(0.0),
        min_ebar_pct: all
            .ebar_pct
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .min(f64::MAX),
        final_kl: all.kl.last().copied().unwrap_or(0.0),
        max_kl: all.kl.iter().copied().fold(0.0, f64::max),
        ticks: n as u64,
        sim_time: all.t.last().copied().unwrap_or(0.0),
        ..CompareSummary::default()
    };
    let stride = n.div_ceil(MAX_POINTS).max(1);
    let pick = |v: &[f64]| {
        let mut out: Vec<f64> = v.iter().step_by(stride).copied().collect();
        if n > 0 && (n - 1) % stride != 0 {
            out.push(v[n - 1]); // always the last point
        }
        out
    };
    let series = Series {
        t: pick(&all.t),
        ebar_pct: pick(&all.ebar_pct),
        kl: pick(&all.kl),
    };
    Ok((series, summary))
}

/// A zip of every downloadable file of the recording in `dir` (plus `trial.json`), each
/// under `<id>/`.
pub fn archive(id: &str, dir: &Path) -> Result<Vec<u8>, StationError> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| StationError::Internal(e.to_string()))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| downloadable(n) || n == "trial.json")
        .collect();
    names.sort();
    let total: u64 = names
        .iter()
        .filter_map(|n| std::fs::metadata(dir.join(n)).ok())
        .map(|m| m.len())
        .sum();
    if total > MAX_ARCHIVE {
        return Err(StationError::invalid(
            "id",
            format!("the recording is {total} bytes, more than one archive takes ({MAX_ARCHIVE}); download its files one by one"),
        ));
    }
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    let io = |e: std::io::Error| StationError::Internal(e.to_string());
    for n in names {
        let bytes = std::fs::read(dir.join(&n)).map_err(io)?;
        zip.start_file(format!("{id}/{n}"), opts)
            .map_err(|e| StationError::Internal(e.to_string()))?;
        zip.write_all(&bytes).map_err(io)?;
    }
    let out = zip
        .finish()
        .map_err(|e| StationError::Internal(e.to_string()))?;
    Ok(out.into_inner())
}

/// The ids of `ids=a,b,...` (2..=MAX_COMPARE, distinct).
pub(crate) fn compare_ids(query: Option<&str>) -> Result<Vec<String>, ApiError> {
    let mut ids = None;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        if k != "ids" {
            return Err(ApiError::Invalid {
                field: k.chars().take(64).collect(),
                message: "unknown query parameter (only ids)".into(),
            });
        }
        let list: Vec<String> = v
            .split(',')
            .map(|s| s.replace("%2C", ",").trim().to_string())
            .filter(|s| !s.is_empty())
            .collect();
        ids = Some(list);
    }
    let mut ids = ids.unwrap_or_default();
    ids.dedup();
    if !(1..=MAX_COMPARE).contains(&ids.len()) {
        return Err(ApiError::Invalid {
            field: "ids".into(),
            message: format!("give 1..={MAX_COMPARE} trial ids, comma-separated"),
        });
    }
    Ok(ids)
}

#[utoipa::path(delete, path = "/api/v1/trials/{id}", params(("id" = String, Path)), responses(
    (status = 204, description = "the recording is deleted"), (status = 404, body = Problem),
    (status = 409, body = Problem, description = "the trial is running")))]
pub(crate) async fn delete_trial(
    State(s): State<AppState>,
    UrlPath(id): UrlPath<String>,
) -> Result<StatusCode, ApiError> {
    s.station.delete_trial(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

#[utoipa::path(put, path = "/api/v1/trials/{id}/annotation", params(("id" = String, Path)),
    request_body = Annotation, responses(
    (status = 200, body = Annotation), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub(crate) async fn annotate(
    State(s): State<AppState>,
    UrlPath(id): UrlPath<String>,
    body: Bytes,
) -> Result<Json<Annotation>, ApiError> {
    let a: Annotation = parse_object(&body)?;
    a.check()?;
    Ok(Json(s.station.annotate_trial(&id, a).await?))
}

#[utoipa::path(get, path = "/api/v1/trials/{id}/archive.zip", params(("id" = String, Path)), responses(
    (status = 200, description = "every file of the recording in one zip (`application/zip`)"),
    (status = 404, body = Problem), (status = 422, body = Problem, description = "too large for one archive")))]
pub(crate) async fn archive_zip(
    State(s): State<AppState>,
    UrlPath(id): UrlPath<String>,
) -> Result<Response, ApiError> {
    let bytes = s.station.trial_archive(&id).await?;
    let disposition = format!("attachment; filename=\"{id}.zip\"");
    Ok((
        [
            (header::CONTENT_TYPE, "application/zip".to_string()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        bytes,
    )
        .into_response())
}

#[utoipa::path(get, path = "/api/v1/compare",
    params(("ids" = String, Query, description = "1 to 8 trial ids, comma-separated")),
    responses((status = 200, body = Comparison), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn compare(
    State(s): State<AppState>,
    RawQuery(q): RawQuery,
) -> Result<Json<Comparison>, ApiError> {
    let ids = compare_ids(q.as_deref())?;
    Ok(Json(s.station.compare(&ids).await?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_are_read_downsampled_and_summarised() {
        let mut csv = String::from("tick,t,l2_error_sq,ebar_pct,kl\n");
        for i in 0..2500 {
            let e = 100.0 / (1.0 + i as f64);
            csv.push_str(&format!("{i},{},0.1,{e},{}\n", i as f64 * 0.01, e / 10.0));
        }
        csv.push_str("2500,25.0,0.1"); // torn
        fn rows(text: &str) -> Result<Rows<MetricsRow, &[u8]>, crate::recording::ReadError> {
            Rows::new(text.as_bytes(), "metrics.csv", &["t", "ebar_pct", "kl"])
        }
        let (s, sum) = series(rows(&csv).unwrap()).unwrap();
        assert!(s.t.len() <= MAX_POINTS + 1, "{}", s.t.len());
        assert_eq!(s.t.len(), s.kl.len());
        assert_eq!(*s.t.last().unwrap(), 2499.0 * 0.01);
        assert_eq!(sum.ticks, 2500);
        assert_eq!(sum.final_ebar_pct, 100.0 / 2500.0);
        assert_eq!(sum.min_ebar_pct, 100.0 / 2500.0);
        assert_eq!(sum.max_kl, 10.0);
        assert!(rows("tick,t\n1,2\n").is_err());
    }

    #[test]
    fn annotations_and_ids_are_checked() {
        let ok = Annotation {
            note: "good run".into(),
            tags: vec!["kp-sweep".into()],
        };
        ok.check().unwrap();
        let long = Annotation {
            note: "x".repeat(MAX_NOTE + 1),
            ..Annotation::default()
        };
        assert!(
            matches!(long.check(), Err(StationError::Invalid { field, .. }) if field == "note")
        );
        let bad_tag = Annotation {
            tags: vec!["a".into(), "".into()],
            ..Annotation::default()
        };
        assert!(
            matches!(bad_tag.check(), Err(StationError::Invalid { field, .. }) if field == "tags[1]")
        );
        assert_eq!(compare_ids(Some("ids=a,b")).unwrap(), ["a", "b"]);
        assert!(compare_ids(Some("ids=")).is_err());
        assert!(compare_ids(Some("x=1")).is_err());
        let nine: Vec<String> = (0..9).map(|i| i.to_string()).collect();
        assert!(compare_ids(Some(&format!("ids={}", nine.join(",")))).is_err());
    }

    #[test]
    fn an_archive_holds_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("metrics.csv"), "tick,t\n0,0\n").unwrap();
        std::fs::write(dir.path().join("trial.json"), "{}").unwrap();
        std::fs::write(dir.path().join("secret.key"), "no").unwrap();
        let z = archive("x", dir.path()).unwrap();
        let mut r = zip::ZipArchive::new(std::io::Cursor::new(z)).unwrap();
        let mut names: Vec<String> = (0..r.len())
            .map(|i| r.by_index(i).unwrap().name().to_string())
            .collect();
        names.sort();
        assert_eq!(names, ["x/metrics.csv", "x/trial.json"]);
        let mut text = String::new();
        std::io::Read::read_to_string(&mut r.by_name("x/metrics.csv").unwrap(), &mut text).unwrap();
        assert_eq!(text, "tick,t\n0,0\n");
    }
}
