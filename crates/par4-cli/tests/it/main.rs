//! The integration tests of `par4`, in one test binary: one module per area, and `common`,
//! the helpers they share (running the binary, finding fixtures).

mod bad_inputs;
mod common;
mod fuzz;
mod html_report;
mod interrupt;
mod jobs;
mod kinematics;
mod model;
mod numerical;
mod outliers;
mod plan;
mod plan_rows;
mod progress;
mod repeat_shots;
mod studies;
mod study_design;
