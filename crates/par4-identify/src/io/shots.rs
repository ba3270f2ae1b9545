//! Repeated shots of one target: a robust location, the shots far from their siblings, and
//! the check that they were taken at one pose, shared by the measurement table (rows with the
//! same id) and the tracker export (shots of the same target name).
//!
//! The rule (`docs/robustness.md`, "Repeated shots"):
//!
//! 1. The spread of repeats is pooled over every repeated target of the file: for each shot,
//!    the squared distance to its closest sibling, divided by the median of that quantity for
//!    Gaussian shots of unit per-coordinate noise in a target of as many shots
//!    ([`CLOSEST_SIBLING_MEDIAN`]); the noise estimate s is the square root of the median of
//!    these, at least [`REPEAT_SCALE_FLOOR_MM`]. The closest sibling of a good shot is a good
//!    shot whenever a target has at least two, so one blunder in a target of three does not
//!    inflate s, even when that target is the only one repeated.
//! 2. In each target, while at least three shots are kept, every kept shot is compared with
//!    the mean of the other kept shots: r = |p - mean of the others| sqrt((m - 1) / m) for m
//!    kept shots, which for Gaussian shots of per-coordinate noise sigma is sigma times a
//!    chi with 3 degrees of freedom. The shot with the largest r / s is left out of the
//!    location if r / s is above [`REPEAT_OUTLIER_THRESHOLD`], and the comparison repeats with
//!    the others; one shot at a time, because a blunder drags the mean of the others and
//!    makes its siblings look off too.
//! 3. Two kept shots cannot be told apart: if r / s (r = their distance / sqrt 2) is above the
//!    threshold both are flagged, and both stay in the location.
//! 4. The location is the mean of the kept shots.

use par4_model::Joints;

use super::table::parse_error;
use crate::IdentifyError;

/// How far (rad) the joint readings of repeated shots of one id may differ before the rows are
/// refused instead of combined: 1e-4 rad (about 0.0057 deg, 0.035 mm at the tip of a 350 mm
/// arm). Repeated shots are taken without moving the robot, so their readings differ by
/// encoder noise only; a larger difference means the id was reused for another pose.
pub const REPEAT_JOINT_TOLERANCE_RAD: f64 = 1e-4;

/// A shot is far from its siblings when its distance to their mean, scaled to one noise
/// standard deviation per coordinate, is above this: for Gaussian shots the scaled distance
/// is a chi with 3 degrees of freedom, above 6 with probability 7.5e-8 (the threshold of the
/// per-shot outlier test of the identification).
pub const REPEAT_OUTLIER_THRESHOLD: f64 = 6.0;

/// The noise estimate of repeats never falls below this (mm): tracker exports round
/// coordinates to a micrometre or so, and shots that agree to the rounding would otherwise
/// make a micrometre look like a blunder.
pub const REPEAT_SCALE_FLOOR_MM: f64 = 1e-3;

/// The median of min_j |p_i - p_j|^2 over the siblings j of a shot i, for n shots of a target
/// with independent unit Gaussian noise on each coordinate, for n = 2 (index 0) to 12. For
/// n = 2 it is twice the median of chi-square with 3 degrees of freedom (2 x 2.36597); the
/// others were computed by Monte Carlo (400 000 shots each) and are checked by the test
/// `closest_sibling_medians_match_monte_carlo`.
pub const CLOSEST_SIBLING_MEDIAN: [f64; 11] = [
    4.731_95, 2.939_3, 2.214_9, 1.812_6, 1.565_6, 1.377_7, 1.238_7, 1.134_4, 1.049_5, 0.975_6,
    0.913_5,
];

/// Targets with more shots than this enter the noise estimate with their first this many
/// shots only (the table of [`CLOSEST_SIBLING_MEDIAN`] ends there).
const SCALE_SHOTS: usize = CLOSEST_SIBLING_MEDIAN.len() + 1;

/// A repeated shot far from its siblings.
#[derive(Debug, Clone, PartialEq)]
pub struct RepeatOutlier {
    /// 0-based index of the measurement (the combined target) in
    /// [`Measurements::rows`](super::Measurements::rows).
    pub row: usize,
    /// The target's id or name.
    pub id: String,
    /// 1-based source line of the shot (the table line, or the tracker export line).
    pub line: usize,
    /// Distance (mm) of the shot to the mean of its siblings (the kept shots other than it).
    pub distance_mm: f64,
    /// That distance scaled as the rule compares it with [`REPEAT_OUTLIER_THRESHOLD`]:
    /// r / s with r = distance sqrt((m - 1) / m) for m shots compared.
    pub statistic: f64,
    /// Whether the shot was left out of the location. A target whose last two kept shots
    /// disagree has both flagged and kept: which one is off cannot be told.
    pub left_out: bool,
}

/// One shot as the joint check sees it: where it was read and what it holds.
pub(crate) struct Shot<'a> {
    pub line: usize,
    pub joints: &'a Joints,
}

/// The location of one target's shots.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Location {
    /// The mean of the kept shots (mm).
    pub point: [f64; 3],
    /// The largest distance of a kept shot to `point` (mm).
    pub spread_mm: f64,
    /// The shots flagged, by their index in the target's shots: (index, distance to the
    /// mean of its siblings in mm, statistic, left out of the location).
    pub flagged: Vec<(usize, f64, f64, bool)>,
}

/// The locations of every target of a file and the noise estimate they were judged by.
pub(crate) struct Combined {
    /// One per target, in the given order; None when finite shots are so far apart (beyond
    /// about 1e154 mm) that their location or spread overflows.
    pub locations: Vec<Option<Location>>,
    /// The noise estimate s (mm per coordinate), None when no target has two shots.
    pub scale_mm: Option<f64>,
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Combines the shots of every target (`targets[t]` the shots of target t) with the rule of
/// the module documentation and `threshold` (the readers use [`REPEAT_OUTLIER_THRESHOLD`]).
///
/// Everything is computed on offsets to the first shot of each target, so identical shots
/// combine to exactly themselves and large tracker coordinates (metres away from the
/// tracker) lose no digits.
pub(crate) fn combine_shots(targets: &[&[[f64; 3]]], threshold: f64) -> Combined {
    let offsets: Vec<Vec<[f64; 3]>> = targets
        .iter()
        .map(|shots| {
            let first = shots.first().copied().unwrap_or_default();
            shots
                .iter()
                .map(|p| [0, 1, 2].map(|k| p[k] - first[k]))
                .collect()
        })
        .collect();
    let scale_mm = noise_estimate(&offsets);
    let locations = targets
        .iter()
        .zip(&offsets)
        .map(|(shots, offsets)| {
            let first = shots.first().copied().unwrap_or_default();
            locate(
                offsets,
                scale_mm.unwrap_or(REPEAT_SCALE_FLOOR_MM),
                threshold,
            )
            .map(|mut location| {
                location.point = [0, 1, 2].map(|k| first[k] + location.point[k]);
                location
            })
        })
        .map(|location| {
            location.filter(|l| {
                l.point.iter().all(|v| v.is_finite())
                    && l.spread_mm.is_finite()
                    && l.flagged.iter().all(|f| f.1.is_finite())
            })
        })
        .collect();
    Combined {
        locations,
        scale_mm,
    }
}

/// The pooled noise estimate of the module documentation, step 1.
fn noise_estimate(offsets: &[Vec<[f64; 3]>]) -> Option<f64> {
    let mut scaled: Vec<f64> = Vec::new();
    for shots in offsets.iter().filter(|s| s.len() >= 2) {
        let shots = &shots[..shots.len().min(SCALE_SHOTS)];
        let median = CLOSEST_SIBLING_MEDIAN[shots.len() - 2];
        for (i, p) in shots.iter().enumerate() {
            let closest = shots
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, q)| distance(p, q).powi(2))
                .fold(f64::INFINITY, f64::min);
            scaled.push(closest / median);
        }
    }
    if scaled.is_empty() {
        return None;
    }
    let middle = scaled.len() / 2;
    let (_, median, _) = scaled.select_nth_unstable_by(middle, f64::total_cmp);
    Some(median.sqrt().max(REPEAT_SCALE_FLOOR_MM))
}

/// Steps 2 to 4 of the module documentation for one target's shots (offsets to its first).
fn locate(shots: &[[f64; 3]], scale_mm: f64, threshold: f64) -> Option<Location> {
    let mut kept: Vec<usize> = (0..shots.len()).collect();
    let mut flagged = Vec::new();
    let sum_of = |kept: &[usize]| {
        kept.iter().fold([0.0; 3], |s, &i| {
            [s[0] + shots[i][0], s[1] + shots[i][1], s[2] + shots[i][2]]
        })
    };
    while kept.len() >= 2 {
        let m = kept.len() as f64;
        let sum = sum_of(&kept);
        let (worst, distance_mm) = kept
            .iter()
            .map(|&i| {
                let others = [0, 1, 2].map(|k| (sum[k] - shots[i][k]) / (m - 1.0));
                (i, distance(&shots[i], &others))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        let statistic = distance_mm * ((m - 1.0) / m).sqrt() / scale_mm;
        if statistic.is_nan() || statistic <= threshold {
            break;
        }
        if kept.len() == 2 {
            for &i in &kept {
                flagged.push((i, distance_mm, statistic, false));
            }
            break;
        }
        flagged.push((worst, distance_mm, statistic, true));
        kept.retain(|&i| i != worst);
    }
    let n = kept.len() as f64;
    let sum = sum_of(&kept);
    let point = sum.map(|s| s / n.max(1.0));
    let spread_mm = kept
        .iter()
        .map(|&i| distance(&shots[i], &point))
        .fold(0.0, f64::max);
    Some(Location {
        point,
        spread_mm,
        flagged,
    })
}

/// Checks that the shots of one id were taken at the same joints and returns their mean
/// joints. `q_cells` are the 0-based cells of q0..q3 in the rows, for the errors.
pub(crate) fn mean_joints(
    id: &str,
    first: &Shot<'_>,
    others: &[Shot<'_>],
    q_cells: [usize; 4],
    source: &str,
) -> Result<Joints, IdentifyError> {
    for shot in others {
        for k in 0..4 {
            let (a, b) = (first.joints.0[k], shot.joints.0[k]);
            if (a - b).abs() > REPEAT_JOINT_TOLERANCE_RAD {
                return Err(parse_error(
                    source,
                    shot.line,
                    Some(q_cells[k]),
                    format!(
                        "id `{id}` repeats line {} but joint q{k} differs: {:.6} deg here, \
                         {:.6} deg on line {}; repeated shots must agree within {} rad \
                         ({:.4} deg) - is the id reused for another pose?",
                        first.line,
                        b.to_degrees(),
                        a.to_degrees(),
                        first.line,
                        REPEAT_JOINT_TOLERANCE_RAD,
                        REPEAT_JOINT_TOLERANCE_RAD.to_degrees()
                    ),
                ));
            }
        }
    }
    let shots = || std::iter::once(first).chain(others);
    let n = (1 + others.len()) as f64;
    let mut offset = [0.0; 4];
    for shot in shots() {
        for k in 0..4 {
            offset[k] += shot.joints.0[k] - first.joints.0[k];
        }
    }
    Ok(Joints(
        [0, 1, 2, 3].map(|k| first.joints.0[k] + offset[k] / n),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// `targets` targets of `shots` shots each with Gaussian noise of `sigma` mm per
    /// coordinate around points a metre or more from the tracker.
    fn clean(rng: &mut ChaCha8Rng, targets: usize, shots: usize, sigma: f64) -> Vec<Vec<[f64; 3]>> {
        (0..targets)
            .map(|t| {
                let centre = [1000.0 + t as f64, -2000.0, 3000.0 - 0.5 * t as f64];
                (0..shots)
                    .map(|_| {
                        centre.map(|c| {
                            let e: f64 = StandardNormal.sample(rng);
                            c + sigma * e
                        })
                    })
                    .collect()
            })
            .collect()
    }

    fn slices(targets: &[Vec<[f64; 3]>]) -> Vec<&[[f64; 3]]> {
        targets.iter().map(Vec::as_slice).collect()
    }

    /// The probability that a chi with 3 degrees of freedom exceeds x: the integral of its
    /// density sqrt(2 / pi) u^2 exp(-u^2 / 2) from x on, by Simpson's rule (the tail past
    /// x + 12 is below 1e-30).
    fn chi3_above(x: f64) -> f64 {
        let density = |u: f64| (2.0 / std::f64::consts::PI).sqrt() * u * u * (-0.5 * u * u).exp();
        let steps = 20_000;
        let h = 12.0 / steps as f64;
        let sum: f64 = (0..=steps)
            .map(|i| {
                let weight = if i == 0 || i == steps {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                weight * density(x + h * i as f64)
            })
            .sum();
        sum * h / 3.0
    }

    #[test]
    fn the_chi_3_tail_is_right() {
        // P(chi-square(3) > 9) and the threshold's 7.5e-8 of the documentation.
        assert!(
            (chi3_above(3.0) - 0.029_291).abs() < 1e-6,
            "{}",
            chi3_above(3.0)
        );
        assert!(
            (chi3_above(6.0) / 7.5e-8 - 1.0).abs() < 0.02,
            "{}",
            chi3_above(6.0)
        );
        assert!((chi3_above(0.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn closest_sibling_medians_match_monte_carlo() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (k, &expected) in CLOSEST_SIBLING_MEDIAN.iter().enumerate() {
            let n = k + 2;
            let targets = clean(&mut rng, 40_000 / n, n, 1.0);
            let mut closest: Vec<f64> = Vec::new();
            for shots in &targets {
                for (i, p) in shots.iter().enumerate() {
                    let c = (0..n)
                        .filter(|&j| j != i)
                        .map(|j| distance(p, &shots[j]).powi(2))
                        .fold(f64::INFINITY, f64::min);
                    closest.push(c);
                }
            }
            closest.sort_by(f64::total_cmp);
            let median = closest[closest.len() / 2];
            // 40000 draws give the median to about 1 % (one standard deviation).
            assert!(
                (median / expected - 1.0).abs() < 0.04,
                "{n} shots: median {median}, table {expected}"
            );
        }
        // n = 2 is exact: |p - q|^2 is 2 chi-square(3).
        assert!((CLOSEST_SIBLING_MEDIAN[0] - 2.0 * 2.365_973_884).abs() < 1e-4);
    }

    #[test]
    fn the_noise_estimate_is_the_noise_of_the_shots() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let sigma = 0.015 / 3f64.sqrt();
        for shots in [2, 3, 5, 12, 20] {
            let targets = clean(&mut rng, 4000 / shots, shots, sigma);
            let s = combine_shots(&slices(&targets), REPEAT_OUTLIER_THRESHOLD)
                .scale_mm
                .unwrap();
            assert!(
                (s / sigma - 1.0).abs() < 0.06,
                "{shots} shots: s = {s} for sigma {sigma}"
            );
        }
    }

    /// The false-alarm rate of the rule on clean shots, against the chi(3) it assumes: with
    /// two shots a target is flagged exactly when its statistic is above the threshold, with
    /// probability P(chi(3) > T); with n shots at least that and at most n times that.
    #[test]
    fn false_alarm_rate_on_clean_shots_is_that_of_chi_3() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let sigma = 0.0087;
        let targets = 20_000;
        for threshold in [2.5, 3.0, 3.5] {
            let p = chi3_above(threshold);
            for shots in [2, 3, 5] {
                let data = clean(&mut rng, targets, shots, sigma);
                let combined = combine_shots(&slices(&data), threshold);
                let flagged = combined
                    .locations
                    .iter()
                    .filter(|l| !l.as_ref().unwrap().flagged.is_empty())
                    .count() as f64;
                let rate = flagged / targets as f64;
                // Four binomial standard deviations either side, and the few per cent the
                // estimated scale adds or takes.
                let sd = (p * (1.0 - p) / targets as f64).sqrt();
                let (low, high) = if shots == 2 {
                    (0.93 * p - 4.0 * sd, 1.07 * p + 4.0 * sd)
                } else {
                    (0.93 * p - 4.0 * sd, 1.07 * shots as f64 * p + 4.0 * sd)
                };
                assert!(
                    (low..high).contains(&rate),
                    "T = {threshold}, {shots} shots: {rate} flagged, P(chi(3) > T) = {p}"
                );
            }
        }
        // At the default the rate is 7.5e-8 per shot: 60000 clean shots flag none.
        let data = clean(&mut rng, targets, 3, sigma);
        let combined = combine_shots(&slices(&data), REPEAT_OUTLIER_THRESHOLD);
        assert!(
            combined
                .locations
                .iter()
                .all(|l| l.as_ref().unwrap().flagged.is_empty())
        );
    }

    #[test]
    fn a_blunder_among_three_shots_is_left_out_and_named() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let sigma = 0.0087;
        // The only repeated target of the file, and the same among many repeated ones.
        for others in [0, 40] {
            let mut data = clean(&mut rng, 1 + others, 3, sigma);
            let good = [data[0][0], data[0][2]];
            data[0][1][1] += 1.5;
            let combined = combine_shots(&slices(&data), REPEAT_OUTLIER_THRESHOLD);
            let location = combined.locations[0].as_ref().unwrap();
            let mean = [0, 1, 2].map(|k| 0.5 * (good[0][k] + good[1][k]));
            assert!(distance(&location.point, &mean) < 1e-9, "{:?}", location);
            assert_eq!(location.flagged.len(), 1, "{:?}", location.flagged);
            let (shot, distance_mm, statistic, left_out) = location.flagged[0];
            assert_eq!((shot, left_out), (1, true));
            assert!((distance_mm - distance(&data[0][1], &mean)).abs() < 1e-9);
            assert!(statistic > 50.0, "{statistic}");
            let s = combined.scale_mm.unwrap();
            assert!(s < 3.0 * sigma, "scale {s}");
            assert!(
                combined.locations[1..]
                    .iter()
                    .all(|l| l.as_ref().unwrap().flagged.is_empty())
            );
        }
    }

    /// Every target of three with a blunder in it: the closest sibling of a good shot is its
    /// good sibling, so the noise estimate stays within twice the noise (it is biased up: a
    /// third of the ratios are the blunders', and the good shots' have one sibling, not two,
    /// to be close to) and every blunder is found.
    #[test]
    fn blunders_in_every_target_do_not_inflate_the_noise_estimate() {
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let sigma = 0.0087;
        let mut data = clean(&mut rng, 200, 3, sigma);
        for (t, shots) in data.iter_mut().enumerate() {
            shots[t % 3][t % 3] -= 0.5;
        }
        let combined = combine_shots(&slices(&data), REPEAT_OUTLIER_THRESHOLD);
        let s = combined.scale_mm.unwrap();
        assert!(s < 2.0 * sigma, "scale {s} for noise {sigma}");
        for (t, location) in combined.locations.iter().enumerate() {
            let flagged = &location.as_ref().unwrap().flagged;
            assert_eq!(flagged.len(), 1, "target {t}: {flagged:?}");
            assert_eq!((flagged[0].0, flagged[0].3), (t % 3, true));
        }
    }

    #[test]
    fn two_shots_that_disagree_are_both_flagged_and_kept() {
        // Beside 20 sound targets of two shots, which give the noise estimate.
        let mut rng = ChaCha8Rng::seed_from_u64(16);
        let mut data = clean(&mut rng, 21, 2, 0.0087);
        data[0] = vec![[10.0, 20.0, 30.0], [10.0, 20.0, 31.0]];
        let combined = combine_shots(&slices(&data), REPEAT_OUTLIER_THRESHOLD);
        let location = combined.locations[0].as_ref().unwrap();
        assert_eq!(location.point, [10.0, 20.0, 30.5]);
        let flags: Vec<(usize, bool)> = location.flagged.iter().map(|f| (f.0, f.3)).collect();
        assert_eq!(flags, [(0, false), (1, false)]);
        assert!((location.flagged[0].1 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn identical_shots_combine_to_themselves_against_the_floor() {
        let p = [-510.83207, 563.87702, -2965.8146];
        let shots = [p, p, p];
        let combined = combine_shots(&[&shots[..]], REPEAT_OUTLIER_THRESHOLD);
        assert_eq!(combined.scale_mm, Some(REPEAT_SCALE_FLOOR_MM));
        let location = combined.locations[0].as_ref().unwrap();
        assert_eq!((location.point, location.spread_mm), (p, 0.0));
        assert!(location.flagged.is_empty());
    }
}
