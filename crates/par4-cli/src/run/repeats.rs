//! Repeated shots of one target far from their siblings, as the measurement readers flag them
//! (`par4_identify::RepeatOutlier`): one terminal warning per shot (the first ten, then a
//! count) and the `repeat_outliers` list of `summary.json`.

use par4_identify::{Measurements, REPEAT_OUTLIER_THRESHOLD, RepeatOutlier};
use serde_json::{Value, json};

/// Warnings listed one per line up to this many; the rest are counted.
const MAX_WARNED: usize = 10;

/// One warning line per repeated shot far from its siblings.
pub fn warn_repeat_outliers(data: &Measurements) {
    for shot in data.repeat_outliers.iter().take(MAX_WARNED) {
        tracing::warn!("{}", describe(shot, &data.source));
    }
    if data.repeat_outliers.len() > MAX_WARNED {
        tracing::warn!(
            "and {} more repeated shots far from their siblings (summary.json lists them all)",
            data.repeat_outliers.len() - MAX_WARNED
        );
    }
}

/// The warning of one shot.
pub fn describe(shot: &RepeatOutlier, source: &str) -> String {
    let what = if shot.left_out {
        "left out of the target's location"
    } else {
        "the target's last two shots disagree and which one is off cannot be told: both kept"
    };
    format!(
        "row {} ({}): the shot on line {} of {source} is {:.3} mm from the mean of its sibling \
         shots (statistic {:.1}, threshold {REPEAT_OUTLIER_THRESHOLD}); {what}",
        shot.row + 1,
        shot.id,
        shot.line,
        shot.distance_mm,
        shot.statistic,
    )
}

/// The `repeat_outliers` list of `summary.json`: per flagged shot its measurement row
/// (1-based, as in every message), id, source line, distance to its siblings (mm), statistic
/// and whether it was left out of the target's location.
pub fn repeat_outliers_json(data: &Measurements) -> Value {
    Value::Array(
        data.repeat_outliers
            .iter()
            .map(|shot| {
                json!({
                    "row": shot.row + 1,
                    "id": shot.id,
                    "line": shot.line,
                    "distance_mm": shot.distance_mm,
                    "statistic": shot.statistic,
                    "left_out": shot.left_out,
                })
            })
            .collect(),
    )
}
