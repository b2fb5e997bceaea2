//! The camera view endpoints on a station whose camera makes no images (the simulated tracker,
//! or a build without `vision`): 404 problem JSON saying why, and `/status` says so.

#[path = "common/api.rs"]
mod api_common;

use api_common::Server;
use serde_json::Value;

#[tokio::test]
async fn no_camera_view_is_a_404_problem_saying_why() {
    let s = Server::start().await;
    for path in ["/camera/frame.jpg", "/camera/stream"] {
        let r = s.get(path).await;
        assert_eq!(r.status().as_u16(), 404, "{path}");
        assert_eq!(r.headers()["content-type"], "application/problem+json");
        let p: Value = r.json().await.unwrap();
        assert_eq!(p["type"], "/problems/not-found");
        let detail = p["detail"].as_str().unwrap();
        assert!(
            detail.contains("no camera view") && detail.contains("simulated"),
            "{detail}"
        );
    }
    let st: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(st["camera"]["view"], false, "{st}");
    assert!(st["camera"]["detail"]
        .as_str()
        .unwrap()
        .contains("simulated"));
    assert_eq!(st["camera"]["stalled"], false);
    let doc: Value = s.get("/openapi.json").await.json().await.unwrap();
    for p in [
        "/api/v1/camera/frame.jpg",
        "/api/v1/camera/stream",
        "/api/v1/trials/{id}/replay",
    ] {
        assert!(doc["paths"].get(p).is_some(), "missing {p}");
    }
}
