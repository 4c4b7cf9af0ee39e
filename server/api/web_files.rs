//! The dashboard's files inside the binary (`rust-embed`): the page (web/), the vendored npm
//! files it loads (uPlot, Swagger UI) and /static, so a release build serves a working page
//! with nothing beside it. A debug build reads the same files from the source tree at run
//! time (rust-embed's default), so editing the page needs no rebuild. `server.web_dir` /
//! `server.static_dir`, when set, serve from those directories instead.
//!
//! build.rs refuses a release build whose vendored files are missing, naming the fix
//! (`make web-deps`): never a page that loads and silently never connects.

use axum::body::Body;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use rust_embed::Embed;

/// web/ without its npm packages and manifests.
#[derive(Embed)]
#[folder = "web/"]
#[exclude = "node_modules/*"]
#[exclude = "package.json"]
#[exclude = "package-lock.json"]
struct Page;

/// The npm files the page loads, served under /vendor.
#[derive(Embed)]
#[folder = "web/node_modules/"]
#[allow_missing = true]
#[include = "uplot/dist/uPlot.esm.js"]
#[include = "uplot/dist/uPlot.min.css"]
#[include = "swagger-ui-dist/swagger-ui-bundle.js"]
#[include = "swagger-ui-dist/swagger-ui.css"]
struct Vendor;

/// static/, served under /static.
#[derive(Embed)]
#[folder = "static/"]
struct Static;

/// The vendored files the page cannot work without (build.rs checks the same list).
pub const VENDORED: [&str; 4] = [
    "uplot/dist/uPlot.esm.js",
    "uplot/dist/uPlot.min.css",
    "swagger-ui-dist/swagger-ui-bundle.js",
    "swagger-ui-dist/swagger-ui.css",
];

/// Which embedded tree a request is for.
#[derive(Clone, Copy, Debug)]
pub enum Tree {
    /// The page; an unknown path without an extension gets index.html (the page's own routes).
    Page,
    Vendor,
    Static,
}

fn get(tree: Tree, path: &str) -> Option<rust_embed::EmbeddedFile> {
    match tree {
        Tree::Page => Page::get(path),
        Tree::Vendor => Vendor::get(path),
        Tree::Static => Static::get(path),
    }
}

/// Answer `uri` (relative to the tree's mount point) from `tree`: the file with its type and
/// an ETag (304 when the browser has it), else 404 naming the path.
pub fn serve(tree: Tree, uri: &Uri, headers: &HeaderMap) -> Response {
    let path = uri.path().trim_start_matches('/');
    let path = if path.is_empty() { "index.html" } else { path };
    let file = get(tree, path).or_else(|| match tree {
        Tree::Page if !path.rsplit('/').next().unwrap_or("").contains('.') => {
            get(tree, "index.html")
        }
        _ => None,
    });
    let Some(file) = file else {
        let missing = match tree {
            Tree::Vendor => format!(
                "/vendor/{path} is not in this build (the vendored npm files: run `make web-deps`)"
            ),
            _ => format!("no file {path}"),
        };
        return (
            StatusCode::NOT_FOUND,
            axum::Json(serde_json::json!({"error": "not_found", "message": missing})),
        )
            .into_response();
    };
    let etag = format!("\"{}\"", hex(&file.metadata.sha256_hash()[..16]));
    if headers
        .get(header::IF_NONE_MATCH)
        .is_some_and(|v| v.as_bytes() == etag.as_bytes())
    {
        return StatusCode::NOT_MODIFIED.into_response();
    }
    let mut res = Response::new(Body::from(file.data.into_owned()));
    let mime = file.metadata.mimetype();
    if let Ok(v) = HeaderValue::from_str(mime) {
        res.headers_mut().insert(header::CONTENT_TYPE, v);
    }
    if let Ok(v) = HeaderValue::from_str(&etag) {
        res.headers_mut().insert(header::ETAG, v);
    }
    // Revalidate every time: a new build must not leave an old page in a browser's cache.
    res.headers_mut()
        .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    res
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
