//! The report's table of repeated shots far from their siblings.

use std::fmt::Write as _;

use par4_identify::{Measurements, REPEAT_OUTLIER_THRESHOLD};

/// Under the "Data" section: the rule and one line per flagged shot; nothing when no target
/// was shot more than once.
pub(super) fn repeat_outlier_table(s: &mut String, data: &Measurements) {
    let Some(scale_mm) = data.repeat_scale_mm else {
        return;
    };
    let _ = writeln!(
        s,
        "\nRepeated shots of a target are combined into the mean of the shots not far from \
         their siblings: a shot whose distance to the mean of the others, over the noise \
         estimate {scale_mm:.4} mm per coordinate pooled over the repeated targets, is above \
         {REPEAT_OUTLIER_THRESHOLD} is left out of its target's location (docs/robustness.md)."
    );
    if data.repeat_outliers.is_empty() {
        let _ = writeln!(s, "\nNo repeated shot is far from its siblings.");
        return;
    }
    let _ = writeln!(
        s,
        "\n| row | id | line | distance to its siblings (mm) | statistic | action |\n| --- | --- | --- | --- | --- | --- |"
    );
    for shot in &data.repeat_outliers {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.4} | {:.1} | {} |",
            shot.row + 1,
            shot.id,
            shot.line,
            shot.distance_mm,
            shot.statistic,
            if shot.left_out {
                "left out of the location"
            } else {
                "kept (the last two shots disagree)"
            }
        );
    }
}
