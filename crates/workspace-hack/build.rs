//! A build script makes cargo take this crate's build-dependencies into account (hakari's
//! `[build-dependencies]` section: the features the workspace's build scripts give those crates).
fn main() {}
