//! The cold FKM's convention by brute force, shared by the `cold_fkm` tests and the
//! `cold_fkm_sweep` example (each includes this file with `#[path]`).

use par4_model::{Joints, Kinematics, Pose};

/// The convention's pose by brute force: warm Newton along the straight joint path from the
/// home pose in `steps` equal steps, each moving the joints by a few thousandths of a degree,
/// with det(df/dx) required to keep its sign at every step. `None` when a step fails.
pub fn dense_continuation(model: &Kinematics, joints: &Joints, steps: usize) -> Option<Pose> {
    let home = model.geometry().home_pose();
    let start = model.ikm(&home).ok()?;
    let mode = model.assembly_mode(&home, &start)?;
    let mut pose = home;
    for k in 1..=steps {
        let t = k as f64 / steps as f64;
        let q = Joints(std::array::from_fn(|i| {
            start.0[i] + t * (joints.0[i] - start.0[i])
        }));
        let (next, next_mode) = model.fkm_with_mode(&q, &pose).ok()?;
        if next_mode != mode {
            return None;
        }
        pose = next;
    }
    Some(pose)
}
