//! Locating `../shared/data/semantickitti-mini` with the project's skip rule.

use std::path::PathBuf;

/// The real-data directory, or `None` (with a message) when it is absent and
/// `LODE_REQUIRE_SHARED_DATA` is not `1`. With `LODE_REQUIRE_SHARED_DATA=1` (CI) a missing
/// directory fails the test.
pub fn kitti_mini() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/semantickitti-mini");
    if dir.join("sequences/00").is_dir() {
        return Some(dir);
    }
    if std::env::var("LODE_REQUIRE_SHARED_DATA").as_deref() == Ok("1") {
        panic!(
            "LODE_REQUIRE_SHARED_DATA=1 but {} is missing: the real-data tests cannot run",
            dir.display()
        );
    }
    eprintln!(
        "skipping: {} not found (set LODE_REQUIRE_SHARED_DATA=1 to fail instead)",
        dir.display()
    );
    None
}
