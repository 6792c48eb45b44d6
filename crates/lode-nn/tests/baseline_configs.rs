//! The shipped baseline configurations (`configs/baselines/*.toml`, the hyperparameters chosen
//! on the synthetic training split) parse, name their own method, and change the built-in
//! (paper) defaults only where the search said so.

use std::path::PathBuf;

use lode_nn::{BaselineConfig, Method};

#[test]
fn baseline_configs_parse_and_name_their_method() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/baselines");
    for method in Method::ALL {
        let path = dir.join(format!("{method}.toml"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let config = BaselineConfig::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(config.method, method, "{}", path.display());
        // The optimisation budget and the loss are the same for every method.
        let defaults = BaselineConfig::for_method(method);
        assert_eq!(
            config.fit.iterations,
            defaults.fit.iterations,
            "{}",
            path.display()
        );
        assert_eq!(config.fit.loss, defaults.fit.loss, "{}", path.display());
    }
}
