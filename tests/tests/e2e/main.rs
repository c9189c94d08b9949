//! End-to-end tests: `larc` driven as a user drives it, on the shared recordings, real Parquet
//! read back and Zenoh on loopback.
//!
//! One test binary, one module per area, so that `cargo test` runs every end-to-end test in
//! parallel (a binary per file would run them one file after another) and links once.

mod causes;
mod decode;
mod degenerate;
mod demo;
mod docs;
mod faults;
mod frontend;
mod localise;
mod names;
mod params;
mod profiles;
mod ray;
mod relocalise;
mod robustness;
mod run;
mod run_folders;
mod verified;
mod vocabulary;
mod waits;
mod zenoh_common;
mod zenoh_localize;
mod zenoh_long_day;
mod zenoh_nodes;
mod zenoh_tls;
