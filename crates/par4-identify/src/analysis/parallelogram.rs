//! What a null direction of the parallelogram defects means (`docs/extended-model.md`,
//! "Identifying the defects").
//!
//! The defects enter the model only through g_i, and the measured point sees them only through
//! the plate rotation omega they cause, multiplied by lever arms. Two things follow, and the
//! analysis names them when the singular value decomposition finds them:
//!
//! - the four `plate_bar_radial` equal give g_i = eta k_i . z0 at every pose, so omega = eta z0
//!   exactly: a constant turn of the plate about z0, a relabelling of theta and constant
//!   offsets, which no measurement of one point sees;
//! - any other null direction is a combination whose rotation the lever arms of the
//!   `[parallelogram]` section (plate joints, reflector, and h for chains 2 and 3) do not turn
//!   into a displacement the measurements see: which combinations those are depends on these
//!   drawing values.

use par4_model::{DEFECTS_PER_CHAIN, PARALLELOGRAM_PARAMETER_COUNT};

/// Position of `plate_bar_radial` among a chain's defects.
const PLATE_BAR_RADIAL: usize = 4;

/// How far from equal the four `plate_bar_radial` of a direction may be, relative to their
/// size, and how much of the direction's defect part may lie elsewhere, to be called the
/// constant turn about z0.
const CONSTANT_TURN_TOLERANCE: f64 = 1e-3;

/// The meaning of a null direction whose defect part is `defects` (any scale).
pub(super) fn describe_defect_direction(defects: &[f64; PARALLELOGRAM_PARAMETER_COUNT]) -> String {
    if is_constant_turn(defects) {
        return "a constant turn of the plate about z0 (the four plate_bar_radial equal), which no measurement of a single reflector sees: leave one plate_bar_radial out of the selection".to_owned();
    }
    "a combination of parallelogram defects whose plate rotation the lever arms of the [parallelogram] section (plate joints, reflector) do not make visible to these measurements: leave one of them out, or measure with other lever arms".to_owned()
}

/// Whether the defect part of a direction is the four `plate_bar_radial` equal (and nothing
/// else).
pub(crate) fn is_constant_turn(defects: &[f64; PARALLELOGRAM_PARAMETER_COUNT]) -> bool {
    let radial: Vec<f64> = (0..4)
        .map(|i| defects[i * DEFECTS_PER_CHAIN + PLATE_BAR_RADIAL])
        .collect();
    let size = radial.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if size == 0.0 {
        return false;
    }
    let equal = radial
        .iter()
        .all(|v| (v - radial[0]).abs() <= CONSTANT_TURN_TOLERANCE * size);
    let elsewhere = defects
        .iter()
        .enumerate()
        .filter(|(k, _)| k % DEFECTS_PER_CHAIN != PLATE_BAR_RADIAL)
        .fold(0.0_f64, |m, (_, v)| m.max(v.abs()));
    equal && elsewhere <= CONSTANT_TURN_TOLERANCE * size
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_constant_turn_is_recognised_and_nothing_else() {
        let mut d = [0.0; PARALLELOGRAM_PARAMETER_COUNT];
        for i in 0..4 {
            d[i * DEFECTS_PER_CHAIN + PLATE_BAR_RADIAL] = -0.5;
        }
        assert!(is_constant_turn(&d));
        assert!(describe_defect_direction(&d).contains("constant turn"));
        let mut unequal = d;
        unequal[PLATE_BAR_RADIAL] = -0.4;
        assert!(!is_constant_turn(&unequal));
        let mut mixed = d;
        mixed[0] = 0.1;
        assert!(!is_constant_turn(&mixed));
        assert!(!is_constant_turn(&[0.0; PARALLELOGRAM_PARAMETER_COUNT]));
    }
}
