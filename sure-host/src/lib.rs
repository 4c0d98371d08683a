//! `sure-host`: std-side tooling around `sure-core`.
