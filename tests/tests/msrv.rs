//! One MSRV: the workspace's `rust-version`, inherited by every crate and stated by the README.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn every_crate_inherits_the_workspace_msrv_and_the_readme_states_it() {
    let ws: toml::Table = read(&root().join("Cargo.toml")).parse().unwrap();
    let msrv = ws["workspace"]["package"]["rust-version"]
        .as_str()
        .expect("workspace rust-version");
    let members = ws["workspace"]["members"].as_array().expect("members");
    let mut manifests: Vec<PathBuf> = members
        .iter()
        .map(|m| root().join(m.as_str().unwrap()).join("Cargo.toml"))
        .collect();
    manifests.push(root().join("xtask/Cargo.toml"));
    for m in &manifests {
        let t: toml::Table = read(m).parse().unwrap();
        let rv = &t["package"]["rust-version"];
        assert_eq!(
            rv.get("workspace").and_then(toml::Value::as_bool),
            Some(true),
            "{}: rust-version must be `rust-version.workspace = true`, found {rv}",
            m.display()
        );
    }
    let readme = read(&root().join("README.md"));
    assert!(
        readme.contains(&format!("({msrv} or newer)")),
        "README.md must state the MSRV as \"({msrv} or newer)\""
    );
}
