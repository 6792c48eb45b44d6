//! The shipped baseline configurations (`configs/baselines/*.toml`, the hyperparameters chosen
//! on the synthetic training split) parse, name their own method, and change the built-in
//! (paper) defaults only where the searches said so: the loss and the points an iteration are
//! the same for every method, the iterations are the budget search's (docs/RESULTS.md, "The
//! budget of the fits").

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
        // The loss and the points an iteration are the same for every method.
        let defaults = BaselineConfig::for_method(method);
        assert_eq!(config.fit.loss, defaults.fit.loss, "{}", path.display());
        assert_eq!(
            config.fit.on_surface,
            defaults.fit.on_surface,
            "{}",
            path.display()
        );
        assert_eq!(
            config.fit.off_surface,
            defaults.fit.off_surface,
            "{}",
            path.display()
        );
        assert_eq!(config.fit.lr, defaults.fit.lr, "{}", path.display());
        // The iterations are the smallest of the searched budgets (400 / 800 / 1,600) within a
        // point of the best measured on the training frame.
        let searched = match method {
            Method::Siren | Method::Digs => 800,
            Method::Ff => 1600,
            Method::Bacon => 400,
        };
        assert_eq!(config.fit.iterations, searched, "{}", path.display());
    }
}
