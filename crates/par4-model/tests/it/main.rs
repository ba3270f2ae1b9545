//! The integration tests of par4-model, in one binary (one link instead of one per file).
//!
//! - `properties`: property tests of the IKM/FKM round trip, the batch kernels and every
//!   analytic Jacobian against central finite differences;
//! - `cold_fkm`: the cold FKM returns the home pose's assembly mode or a typed error, on the
//!   row that used to end on another closure solution and on a sweep of random geometries;
//! - `reference`: the reference cases of an independent implementation (`fixtures/reference`);
//! - `tilt`: the tilted motor axes (the extension of the model): reference cases, round trips,
//!   every derivative with tilt, and the paper's formulas when every tilt is zero;
//! - `parallelogram`: non-perfect forearm parallelograms (the extension beyond hypotheses i and
//!   iv): every closure derivative and sensitivity against differences, the round trip, the
//!   paper's model when they are perfect, the first-order model against an exact closure, and
//!   the `[parallelogram]` section of the geometry files;
//! - `fuzz_geometry`: no geometry file can make the TOML reader panic;
//! - `mutate`: the input mutations the fuzz tests use. It stays at `tests/mutate/mod.rs`
//!   because the fuzz tests of par4-identify and par4-cli include it from there by path.
//!
//! Proptest keeps the failures it found next to the source tree it was given: for a module of
//! this binary, `tests/proptest-regressions/<module>.txt` (checked in).

mod cold_fkm;
mod follow;
mod fuzz_geometry;
#[path = "../mutate/mod.rs"]
mod mutate;
mod parallelogram;
mod properties;
mod reference;
mod tilt;
