//! Locating `../shared/data/*` with the project's skip rule.

#![allow(dead_code)]

use std::path::PathBuf;

/// The real-data directory, or `None` (with a message) when it is absent and
/// `LODE_REQUIRE_SHARED_DATA` is not `1`. With `LODE_REQUIRE_SHARED_DATA=1` (CI) a missing
/// directory fails the test.
pub fn kitti_mini() -> Option<PathBuf> {
    shared_data("semantickitti-mini", "sequences/00")
}

/// `../shared/data/NAME` when it holds `inner`, under the same skip rule as [`kitti_mini`].
pub fn shared_data(name: &str, inner: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data")
        .join(name);
    if dir.join(inner).exists() {
        return Some(dir);
    }
    if std::env::var("LODE_REQUIRE_SHARED_DATA").as_deref() == Ok("1") {
        panic!(
            "LODE_REQUIRE_SHARED_DATA=1 but {} is missing: the real-data tests cannot run",
            dir.join(inner).display()
        );
    }
    eprintln!(
        "skipping: {} not found (set LODE_REQUIRE_SHARED_DATA=1 to fail instead)",
        dir.join(inner).display()
    );
    None
}
