//! The shipped baseline configurations (`configs/baselines/*.toml`) parse and are exactly the
//! built-in defaults of their method, so `lode fit` without `--config` runs what they say.

use std::path::PathBuf;

use lode_nn::{BaselineConfig, Method};

#[test]
fn baseline_configs_are_the_builtin_defaults() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/baselines");
    for method in Method::ALL {
        let path = dir.join(format!("{method}.toml"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let config = BaselineConfig::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(config, BaselineConfig::for_method(method), "{}", path.display());
    }
}
