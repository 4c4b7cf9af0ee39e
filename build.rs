//! Build check: the page's vendored npm files (web/node_modules, from `make web-deps`) are
//! embedded in the binary by `api::web_files`. A release build without them would serve a
//! page that never connects, so it fails here and says how to fix it; a debug build (which
//! reads the files from disk at run time) only warns.

use std::path::Path;

/// The files `api::web_files::VENDORED` lists.
const VENDORED: [&str; 4] = [
    "uplot/dist/uPlot.esm.js",
    "uplot/dist/uPlot.min.css",
    "swagger-ui-dist/swagger-ui-bundle.js",
    "swagger-ui-dist/swagger-ui.css",
];

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=web/node_modules/.package-lock.json");
    let missing: Vec<&str> = VENDORED
        .iter()
        .copied()
        .filter(|f| !Path::new("web/node_modules").join(f).is_file())
        .collect();
    if missing.is_empty() {
        return;
    }
    let message = format!(
        "the page's vendored npm files are missing from web/node_modules ({}): run `make web-deps` \
         (npm ci in web/) and build again",
        missing.join(", ")
    );
    if std::env::var("PROFILE").as_deref() == Ok("release") {
        eprintln!("error: {message}");
        std::process::exit(1);
    }
    println!("cargo:warning={message}");
}
