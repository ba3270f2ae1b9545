//! The outlier test of `identify`: bad shots found and left out in every formulation, the
//! result of `outliers = "keep"` when none is, masking, swamping and the cap.

use crate::common;

use par4_identify::{
    DistanceSolver, Formulation, Identification, IdentifyError, IdentifyOptions, OutlierAction,
    OutlierHandling, OutlierOptions, PairSelection, identify,
};
use par4_model::Geometry;

const SIGMA: f64 = 0.015 / 1.732_050_807_568_877_2;

/// The rows left out as bad shots, ascending.
fn excluded(result: &Identification) -> Vec<usize> {
    let mut rows: Vec<usize> = result
        .outliers
        .iter()
        .filter(|o| o.action == OutlierAction::Excluded)
        .map(|o| o.index)
        .collect();
    rows.sort_unstable();
    rows
}

fn keep() -> OutlierOptions {
    OutlierOptions {
        handling: OutlierHandling::Keep,
        ..OutlierOptions::default()
    }
}

/// The identification of the campaign without the rows `bad` (and their pairs), every shot
/// kept: the reference a test that finds the bad shots must come close to.
fn without(
    c: &common::Campaign,
    points: &[[f64; 3]],
    pairs: &[(usize, usize)],
    bad: &[usize],
    options: &IdentifyOptions,
) -> Identification {
    let rows: Vec<usize> = (0..points.len()).filter(|k| !bad.contains(k)).collect();
    let mut renumber = vec![usize::MAX; points.len()];
    for (j, &k) in rows.iter().enumerate() {
        renumber[k] = j;
    }
    let sub_pairs: Vec<(usize, usize)> = pairs
        .iter()
        .filter(|(a, b)| renumber[*a] != usize::MAX && renumber[*b] != usize::MAX)
        .map(|&(a, b)| (renumber[a], renumber[b]))
        .collect();
    let joints: Vec<_> = rows.iter().map(|&k| c.joints[k]).collect();
    let kept: Vec<_> = rows.iter().map(|&k| points[k]).collect();
    let options = IdentifyOptions {
        outliers: keep(),
        ..options.clone()
    };
    identify(
        &Geometry::par4_nominal(),
        &common::campaign_of(&joints, &kept, &[]),
        &sub_pairs,
        &options,
    )
    .expect("the clean reference")
    .identification
}

/// Checks that `result` left out every bad shot, with at most one good shot besides, and that
/// its geometry is within 1.5 times (or 0.01 mm / 0.001 deg more than) the error of the
/// campaign without the bad shots.
fn check_found(
    what: &str,
    result: &Identification,
    reference: &Identification,
    bad: &[usize],
    truth: &Geometry,
) {
    let found = excluded(result);
    let missed: Vec<usize> = bad.iter().copied().filter(|k| !found.contains(k)).collect();
    let good: Vec<usize> = found.iter().copied().filter(|k| !bad.contains(k)).collect();
    assert!(
        missed.is_empty(),
        "{what}: bad shots {missed:?} missed; found {found:?}"
    );
    assert!(good.len() <= 1, "{what}: good shots {good:?} left out");
    let (mm, deg) = common::parameter_errors(&result.geometry, truth, &result.selection);
    let (mm0, deg0) = common::parameter_errors(&reference.geometry, truth, &reference.selection);
    assert!(
        mm <= (1.5 * mm0).max(mm0 + 0.01) && deg <= (1.5 * deg0).max(deg0 + 0.001),
        "{what}: errors {mm:.4} mm {deg:.5} deg, without the bad shots {mm0:.4} mm {deg0:.5} deg"
    );
    assert!(
        result.report.termination.converged(),
        "{what}: {:?}",
        result.report.termination
    );
    // The inverse formulation compares its geometry on every pair it can assemble, also those
    // of the shots it left out of its own fit.
    let in_pairs = what == "inverse formulation";
    for row in found.iter().filter(|_| !in_pairs) {
        assert!(
            !result.poses[*row].x.is_finite(),
            "{what}: row {row} left out has a pose"
        );
        assert!(
            result.pairs.iter().all(|&(a, b)| a != *row && b != *row),
            "{what}: row {row} left out is still in a pair"
        );
    }
}

/// Every formulation finds the bad shots of an 80-point campaign and identifies the geometry
/// about as well as without them: distances with consecutive pairs (dense), all pairs
/// (streamed), pairs from a list (each shot in two pairs), positions and the inverse
/// formulation.
#[test]
fn every_formulation_leaves_out_the_bad_shots() {
    let mut rng = common::rng(7101);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 80, SIGMA);
    let bad = [5, 22, 47];
    let mut points = c.points.clone();
    common::spoil(&mut points, &bad, &mut rng);
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    let listed: Vec<(usize, usize)> = (0..80).map(|k| (k, (k + 13) % 80)).collect();
    let cases = [
        (
            "distances, consecutive pairs",
            PairSelection::Consecutive.pairs(80).unwrap(),
            IdentifyOptions::default(),
        ),
        (
            "distances, all pairs, streamed",
            PairSelection::All.pairs(80).unwrap(),
            IdentifyOptions {
                distance_solver: DistanceSolver::Streamed,
                ..IdentifyOptions::default()
            },
        ),
        (
            "distances, listed pairs",
            listed,
            IdentifyOptions::default(),
        ),
        (
            "positions",
            PairSelection::Consecutive.pairs(80).unwrap(),
            IdentifyOptions {
                formulation: Formulation::Positions,
                ..IdentifyOptions::default()
            },
        ),
        (
            "inverse formulation",
            PairSelection::Consecutive.pairs(80).unwrap(),
            IdentifyOptions {
                formulation: Formulation::Ikm,
                ..IdentifyOptions::default()
            },
        ),
    ];
    for (what, pairs, options) in cases {
        let result = identify(&Geometry::par4_nominal(), &campaign, &pairs, &options)
            .unwrap_or_else(|e| panic!("{what}: {e}"))
            .identification;
        let reference = without(&c, &points, &pairs, &bad, &options);
        check_found(what, &result, &reference, &bad, &truth);
        let test = result.shot_test.as_ref().expect("the test ran");
        assert_eq!(test.statistic.len(), 80);
        for &k in &bad {
            assert!(
                test.statistic[k] > test.threshold,
                "{what}: row {k} at {}",
                test.statistic[k]
            );
        }
    }
}

/// On clean campaigns a test that leaves no shot out returns the result of
/// `outliers = "keep"` itself; `outliers = "report"` never changes the fit.
#[test]
fn without_exclusion_the_result_is_that_of_keep() {
    let pairs = PairSelection::Consecutive.pairs(80).unwrap();
    let mut untouched = 0;
    for seed in 0..6 {
        let mut rng = common::rng(7200 + seed);
        let truth = common::random_truth(&mut rng, 3.0, 0.3);
        let c = common::campaign(&mut rng, truth, 80, SIGMA);
        let campaign = c.measured();
        let default = identify(
            &Geometry::par4_nominal(),
            &campaign,
            &pairs,
            &IdentifyOptions::default(),
        )
        .unwrap()
        .identification;
        let kept = identify(
            &Geometry::par4_nominal(),
            &campaign,
            &pairs,
            &IdentifyOptions {
                outliers: keep(),
                ..IdentifyOptions::default()
            },
        )
        .unwrap()
        .identification;
        assert!(kept.outliers.is_empty() && kept.shot_test.is_none());
        if default.outliers.is_empty() {
            untouched += 1;
            let (a, b) = (default.geometry.to_vector(), kept.geometry.to_vector());
            let worst = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(worst <= 1e-9, "seed {seed}: {worst:e} from keep");
        }
    }
    assert!(
        untouched >= 5,
        "only {untouched} of 6 clean campaigns kept every shot"
    );
}

/// `outliers = "report"` lists the bad shots and fits them, exactly as `keep` does.
#[test]
fn report_lists_the_bad_shots_and_keeps_them() {
    let mut rng = common::rng(7301);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 80, SIGMA);
    let bad = [12, 60];
    let mut points = c.points.clone();
    common::spoil(&mut points, &bad, &mut rng);
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    let pairs = PairSelection::All.pairs(80).unwrap();
    let with = |handling| IdentifyOptions {
        outliers: OutlierOptions {
            handling,
            ..OutlierOptions::default()
        },
        ..IdentifyOptions::default()
    };
    let reported = identify(
        &Geometry::par4_nominal(),
        &campaign,
        &pairs,
        &with(OutlierHandling::Report),
    )
    .unwrap()
    .identification;
    let kept = identify(
        &Geometry::par4_nominal(),
        &campaign,
        &pairs,
        &with(OutlierHandling::Keep),
    )
    .unwrap()
    .identification;
    assert_eq!(reported.geometry.to_vector(), kept.geometry.to_vector());
    let flagged: Vec<usize> = reported.outliers.iter().map(|o| o.index).collect();
    for k in bad {
        assert!(flagged.contains(&k), "row {k} not reported: {flagged:?}");
    }
    assert!(
        reported
            .outliers
            .iter()
            .all(|o| o.action == OutlierAction::Reported)
    );
    assert!(excluded(&reported).is_empty());
    assert_eq!(reported.pairs.len(), pairs.len());
}

/// Masking: two bad shots in one consecutive pair, and three shots moved by one and the same
/// vector, are all found; with them a 25 mm blunder does not swamp the good shots.
#[test]
fn bad_shots_do_not_mask_each_other_nor_swamp_good_ones() {
    let mut rng = common::rng(7401);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 120, SIGMA);
    let mut points = c.points.clone();
    // One pair, both shots bad.
    common::spoil(&mut points, &[40, 41], &mut rng);
    // Equal offsets: the distances between these three are unchanged.
    let d = common::direction(&mut rng);
    for k in [70, 90, 110] {
        for a in 0..3 {
            points[k][a] += 2.0 * d[a];
        }
    }
    // A blunder far larger than the others.
    let d = common::direction(&mut rng);
    for a in 0..3 {
        points[15][a] += 25.0 * d[a];
    }
    let bad = [15, 40, 41, 70, 90, 110];
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    for (what, pairs) in [
        (
            "consecutive pairs",
            PairSelection::Consecutive.pairs(120).unwrap(),
        ),
        ("all pairs", PairSelection::All.pairs(120).unwrap()),
    ] {
        let options = IdentifyOptions::default();
        let result = identify(&Geometry::par4_nominal(), &campaign, &pairs, &options)
            .unwrap()
            .identification;
        let reference = without(&c, &points, &pairs, &bad, &options);
        check_found(what, &result, &reference, &bad, &truth);
    }
}

/// 40 % of 120 shots bad: more than the cap of 20 %, a numerical failure that lists the worst
/// shots, bad ones first. (With 24 bad shots of only 60 and all pairs, the fit of 22
/// parameters bends so far towards them that no shot fails the test: see
/// `docs/robustness.md`.)
#[test]
fn too_many_bad_shots_are_a_numerical_failure_naming_the_worst() {
    let mut rng = common::rng(7501);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 120, SIGMA);
    let bad: Vec<usize> = (0..120).filter(|k| k % 5 == 1 || k % 5 == 3).collect();
    assert_eq!(bad.len(), 48);
    let mut points = c.points.clone();
    common::spoil(&mut points, &bad, &mut rng);
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    let pairs = PairSelection::All.pairs(120).unwrap();
    let e = identify(
        &Geometry::par4_nominal(),
        &campaign,
        &pairs,
        &IdentifyOptions::default(),
    )
    .expect_err("too many bad shots");
    assert!(e.is_numerical(), "{e}");
    let IdentifyError::TooManyOutliers {
        shots, cap, worst, ..
    } = &e
    else {
        panic!("not TooManyOutliers: {e}");
    };
    assert_eq!((*shots, *cap), (120, 24));
    assert!(worst.len() > *cap, "{} listed", worst.len());
    let message = e.to_string();
    assert!(
        message.contains("more than 24 of the 120 shots (20%)"),
        "{message}"
    );
    assert!(
        message.contains(&format!("row {}", worst[0].row + 1)),
        "{message}"
    );
    // The worst listed are bad shots.
    for shot in worst.iter().take(*cap) {
        assert!(
            bad.contains(&shot.row),
            "good row {} among the worst: {message}",
            shot.row
        );
    }
}
