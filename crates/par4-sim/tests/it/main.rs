//! The integration tests of par4-sim, in one test binary: one module per area.
//!
//! proptest keeps the failing cases of a module `NAME.rs` here in
//! `tests/proptest-regressions/NAME.txt`: it walks up from the source file to the folder
//! holding `main.rs` and writes beside it.

mod design;
mod determinism;
mod extended;
mod extended_uncertainty;
mod measures;
mod outliers;
mod plan;
mod sampling;
mod shot_statistic;
mod studies;
