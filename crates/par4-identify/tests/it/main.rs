//! The integration tests of par4-identify, in one binary (one link instead of one per file).
//!
//! - `campaign_a`: the reference optimum of `fixtures/campaign_a`, reached in both pair modes;
//! - `identification`: simulated campaigns, exact recovery, convergence counts, refusals;
//! - `inverse`: the IKM-residual formulation and the two-stage pipeline;
//! - `extended`: the tilts of the motor axes in every formulation and the model selection;
//! - `jacobian`: the analytic Jacobian of the distance residuals against finite differences;
//! - `streamed`: the streamed normal equations against the dense Jacobian;
//! - `uncertainty`: the reported standard deviations against the spread of the errors;
//! - `registration`: the closed-form rigid registration of eq. 22-25;
//! - `solver`: the Levenberg-Marquardt core on the Moré-Garbow-Hillstrom problems;
//! - `measurements`, `fuzz_readers`: the readers on the import fixtures, bad inputs and fuzz;
//! - `repeat_shots`: the robust location of repeated shots and the shots far from their siblings;
//! - `module_graph`: no import circle between the crate's files or top-level modules;
//! - `losses`: the robust losses (Huber, soft L1, Cauchy) in the solver and every
//!   formulation, their derivatives and corrected blocks against finite differences, masking
//!   and swamping with each loss, and the standard deviations after a robust fit;
//! - `outliers`: the outlier test of `identify`: bad shots left out in every formulation,
//!   masking, swamping, the cap, and the result of `keep` when no shot is left out;
//! - `common`: the campaign simulator the tests share; `mutate`: the input mutations of the
//!   fuzz tests, included from par4-model's tests by path.
//!
//! Proptest keeps the failures it found in `tests/proptest-regressions/<module>.txt`
//! (checked in).

mod campaign_a;
mod common;
mod extended;
mod fuzz_readers;
mod identification;
mod inverse;
mod jacobian;
mod losses;
mod measurements;
mod model_selection;
mod module_graph;
#[path = "../../../par4-model/tests/mutate/mod.rs"]
mod mutate;
mod outliers;
mod parallelogram;
mod registration;
mod repeat_shots;
mod solver;
mod streamed;
mod uncertainty;
