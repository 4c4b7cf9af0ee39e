//! The page served from inside the binary (issue 16, item 5): with no `server.web_dir` the
//! dashboard, its vendored npm files and /static come from `api::web_files` (embedded in a
//! release build; read from the source tree by a debug build, through the same code), each with
//! its type and an ETag; a missing vendored file is a JSON 404 that says how to fix it.

use axum::body::Body;
use axum::http::{Request, StatusCode};
use microsteer::api::app;
use tower::ServiceExt;

use crate::api::{start, test_config};

async fn get(
    router: &axum::Router,
    path: &str,
    etag: Option<&str>,
) -> (StatusCode, String, Option<String>, Vec<u8>) {
    let mut req = Request::builder().uri(path);
    if let Some(tag) = etag {
        req = req.header("if-none-match", tag);
    }
    let res = router
        .clone()
        .oneshot(req.body(Body::empty()).unwrap())
        .await
        .unwrap();
    let status = res.status();
    let kind = res
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let tag = res
        .headers()
        .get("etag")
        .map(|v| v.to_str().unwrap().to_string());
    let body = axum::body::to_bytes(res.into_body(), 64 << 20)
        .await
        .unwrap()
        .to_vec();
    (status, kind, tag, body)
}

#[tokio::test(flavor = "multi_thread")]
async fn the_page_and_its_vendored_files_come_from_the_binary() {
    let config = test_config();
    assert_eq!(
        config.server.web_dir, "",
        "the default serves the built-in page"
    );
    let s = start(config).await;
    let router = app(s.state.clone());

    let (status, kind, tag, body) = get(&router, "/", None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(kind.starts_with("text/html"), "{kind}");
    assert!(String::from_utf8_lossy(&body).contains("EMERGENCY STOP"));
    // The browser's copy is still good: 304, no body.
    let (status, ..) = get(&router, "/", tag.as_deref()).await;
    assert_eq!(status, StatusCode::NOT_MODIFIED);

    for (path, want) in [
        ("/js/main.js", "javascript"),
        ("/css/dashboard.css", "text/css"),
        ("/vendor/uplot/dist/uPlot.esm.js", "javascript"),
        ("/vendor/swagger-ui-dist/swagger-ui-bundle.js", "javascript"),
        ("/static/favicon.svg", "image/svg+xml"),
    ] {
        let (status, kind, _, body) = get(&router, path, None).await;
        assert_eq!(status, StatusCode::OK, "{path}");
        assert!(kind.contains(want), "{path}: {kind}");
        assert!(!body.is_empty(), "{path}");
    }
    // The page's own routes get the page; a missing vendored file says how to fix it.
    let (status, kind, ..) = get(&router, "/runs", None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(kind.starts_with("text/html"));
    let (status, kind, _, body) = get(&router, "/vendor/uplot/dist/missing.js", None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(kind.contains("json"));
    assert!(String::from_utf8_lossy(&body).contains("make web-deps"));
    // What the server keeps out of the page: the npm tree and its manifests.
    let (status, ..) = get(&router, "/package.json", None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    s.handle.shutdown().await;
}
