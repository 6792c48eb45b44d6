//! The `lode` command-line tool.
fn main() {}
