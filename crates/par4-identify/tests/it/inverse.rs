//! The inverse (IKM-residual) formulation: exact recovery by both linear solvers, agreement
//! with the distance formulation, noisy campaigns within their predicted uncertainty, far
//! starts of the two-stage pipeline, excluded rows and refused selections.

use crate::common;

use par4_identify::{
    DistanceSolver, IdentifyError, IdentifyOptions, PairSelection, ParameterSelection,
    RigidTransform, RowFailure, Stage, Start, identify_distances, identify_ikm, identify_inverse,
    identify_positions,
};
use par4_model::{Geometry, ParameterKind, parameter_kind};

fn worst_errors(found: &Geometry, truth: &Geometry, selection: &ParameterSelection) -> (f64, f64) {
    let (a, b) = (found.to_vector(), truth.to_vector());
    let (mut mm, mut deg) = (0.0_f64, 0.0_f64);
    for &i in selection.indices() {
        let e = (a[i] - b[i]).abs();
        match parameter_kind(i) {
            ParameterKind::Length => mm = mm.max(e),
            ParameterKind::Angle => deg = deg.max(e.to_degrees()),
        }
    }
    (mm, deg)
}

fn nominal() -> Geometry {
    Geometry::par4_nominal()
}

#[test]
fn noise_free_campaign_is_recovered_exactly() {
    let mut rng = common::rng(7);
    let truth = common::random_truth(&mut rng, 4.0, 0.5);
    let c = common::campaign(&mut rng, truth, 120, 0.0);
    let options = IdentifyOptions::default();
    let r = identify_inverse(&nominal(), &c.measured(), &options).expect("identification");
    let (mm, deg) = worst_errors(&r.geometry, &truth, &options.selection);
    println!(
        "{} in {} iterations, rms {:.3e} -> {:.3e} mm, worst {mm:.3e} mm {deg:.3e} deg",
        r.report.termination, r.report.iterations, r.before.rms_mm, r.after.rms_mm
    );
    assert!(r.report.termination.converged(), "{:?}", r.report);
    // The 22 parameters and the 6 frame unknowns, all identifiable.
    assert_eq!(r.report.rank, 28);
    assert!(r.excluded.is_empty());
    assert!(mm < 1e-6 && deg < 1e-6, "{mm} mm, {deg} deg");
    // The frame is the inverse of the simulated robot-to-tracker transform.
    let expected = c.frame.inverse();
    let rotation_error = (r.frame.rotation - expected.rotation).abs().max();
    let translation_error = (r.frame.translation - expected.translation).abs().max();
    assert!(
        rotation_error < 1e-9 && translation_error < 1e-6,
        "frame off by {rotation_error:e} (rotation), {translation_error:e} mm"
    );
}

#[test]
fn both_formulations_recover_the_same_truth_without_noise() {
    for seed in [11, 12, 13] {
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 5.0, 0.5);
        let c = common::campaign(&mut rng, truth, 120, 0.0);
        let pairs = PairSelection::Consecutive.pairs(c.joints.len()).unwrap();
        let options = IdentifyOptions {
            start: Start::Nominal,
            ..IdentifyOptions::default()
        };
        let distance = identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &pairs,
            &options,
        )
        .unwrap();
        let inverse = identify_inverse(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &options,
        )
        .unwrap();
        let (d_mm, d_deg) = worst_errors(&distance.geometry, &truth, &options.selection);
        let (i_mm, i_deg) = worst_errors(&inverse.geometry, &truth, &options.selection);
        println!(
            "seed {seed}: distances {d_mm:.2e} mm {d_deg:.2e} deg, inverse {i_mm:.2e} mm {i_deg:.2e} deg"
        );
        assert!(distance.report.termination.converged() && inverse.report.termination.converged());
        assert!(d_mm < 1e-6 && d_deg < 1e-6 && i_mm < 1e-6 && i_deg < 1e-6);
        let (both_mm, both_deg) =
            worst_errors(&distance.geometry, &inverse.geometry, &options.selection);
        assert!(both_mm < 1e-6 && both_deg < 1e-6);
    }
}

/// With noise, each formulation lands within its own predicted uncertainty of the truth: every
/// parameter error is below 5 of the standard deviations the identification reports.
#[test]
fn noisy_campaigns_land_within_their_predicted_uncertainty() {
    let sigma = 0.01;
    let mut worst_ratio = [0.0_f64; 2];
    for seed in 200..210 {
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 5.0, 0.5);
        let c = common::campaign(&mut rng, truth, 120, sigma);
        let pairs = PairSelection::Consecutive.pairs(c.joints.len()).unwrap();
        let options = IdentifyOptions::default();
        let distance = identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &pairs,
            &options,
        )
        .unwrap();
        let inverse = identify_inverse(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &options,
        )
        .unwrap();
        for (f, (geometry, std)) in [
            (distance.geometry, &distance.uncertainty.std),
            (inverse.geometry, &inverse.uncertainty.std),
        ]
        .into_iter()
        .enumerate()
        {
            let (a, b) = (geometry.to_vector(), truth.to_vector());
            for (j, &i) in options.selection.indices().iter().enumerate() {
                let ratio = (a[i] - b[i]).abs() / std[j];
                assert!(
                    ratio.is_finite(),
                    "seed {seed}: no uncertainty for column {j}"
                );
                worst_ratio[f] = worst_ratio[f].max(ratio);
                assert!(
                    ratio < 5.0,
                    "seed {seed}, formulation {f}, parameter {i}: error {:e} is {ratio:.1} std",
                    a[i] - b[i]
                );
            }
        }
        // The joint residuals are arm-weighted joint errors, so with exact joints they are at
        // the tracker noise (about sigma per coordinate along each arm's sensitive direction).
        assert!(inverse.after.rms_mm < 3.0 * sigma, "{:?}", inverse.after);
    }
    println!(
        "largest error / predicted std: distances {:.2}, inverse {:.2}",
        worst_ratio[0], worst_ratio[1]
    );
}

/// The acceptance test of the two-stage pipeline: 100 % convergence to within the noise level
/// from nominal-to-truth errors of up to +-8 mm / +-1 deg, over 50 seeded campaigns.
#[test]
fn two_stage_pipeline_converges_from_far_starts() {
    let sigma = 0.015 / 3f64.sqrt();
    let options = IdentifyOptions::default();
    assert_eq!(options.start, Start::Inverse);
    let pairs = PairSelection::Consecutive.pairs(120).unwrap();
    let mut worst_rms = 0.0_f64;
    for seed in 0..50 {
        let mut rng = common::rng(70_000 + seed);
        let truth = common::random_truth(&mut rng, 8.0, 1.0);
        let c = common::campaign(&mut rng, truth, 120, sigma);
        let r = identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &pairs,
            &options,
        )
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let stage = r.inverse_stage.as_ref().expect("two stages");
        assert!(
            stage.not_used.is_none(),
            "seed {seed}: {:?}",
            stage.not_used
        );
        assert!(
            r.report.termination.converged(),
            "seed {seed}: {}",
            r.report.termination
        );
        // The rms of a distance between two noisy points is sigma sqrt(2) per axis pair;
        // a local minimum leaves a tenth of a millimetre or more.
        assert!(
            r.after.rms_mm < 2.0 * sigma * 2f64.sqrt(),
            "seed {seed}: rms {} mm",
            r.after.rms_mm
        );
        let (mm, deg) = worst_errors(&r.geometry, &truth, &options.selection);
        assert!(
            mm < 0.5 && deg < 0.05,
            "seed {seed}: {mm} mm, {deg} deg from the truth"
        );
        worst_rms = worst_rms.max(r.after.rms_mm);
    }
    println!("50 of 50 converged; worst rms {worst_rms:.4} mm");
}

#[test]
fn rows_out_of_reach_are_excluded_and_named() {
    let mut rng = common::rng(31);
    let truth = common::random_truth(&mut rng, 2.0, 0.2);
    let mut c = common::campaign(&mut rng, truth, 60, 0.0);
    // A gross tracker blunder: the point is a metre away, beyond every arm's reach.
    c.points[17][2] += 1000.0;
    let ids: Vec<Option<String>> = (0..c.joints.len()).map(|k| Some(format!("P{k}"))).collect();
    let r = identify_inverse(
        &nominal(),
        &common::campaign_of(&c.joints, &c.points, &ids),
        &IdentifyOptions::default(),
    )
    .expect("identification");
    assert_eq!(r.excluded.len(), 1, "{:?}", r.excluded);
    assert_eq!(r.excluded[0].index, 17);
    assert_eq!(r.excluded[0].id.as_deref(), Some("P17"));
    assert!(!r.used_rows.contains(&17));
    assert_eq!(r.used_rows.len(), 59);
}

#[test]
fn rank_deficient_selection_is_refused_with_the_rigid_motions_named() {
    for seed in [41, 42, 43] {
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 2.0, 0.2);
        let c = common::campaign(&mut rng, truth, 60, 0.0);
        let options = IdentifyOptions {
            selection: ParameterSelection::all(),
            ..IdentifyOptions::default()
        };
        match identify_inverse(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &options,
        ) {
            Err(IdentifyError::RankDeficient {
                rank, combinations, ..
            }) => {
                // 29 parameters and 6 frame unknowns, less the 4 base motions the frame absorbs.
                assert_eq!(rank, 31, "seed {seed}");
                assert!(
                    combinations.contains("xp0 + xp1 + xp2 + xp3"),
                    "seed {seed}: {combinations}"
                );
            }
            other => panic!("seed {seed}: expected a refusal, got {other:?}"),
        }
    }
}

/// A tracker frame tilted by 90 deg about y (the gimbal lock of Z-Y-X angles) and one turned
/// upside down: the position and inverse formulations (whose frame angles correct the start
/// registration) and the two-stage pipeline all recover the truth.
#[test]
fn tracker_frames_of_any_orientation_are_handled() {
    let mut rng = common::rng(91);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 120, 0.0);
    let back = c.frame.inverse();
    let options = IdentifyOptions::default();
    let pairs = PairSelection::Consecutive.pairs(c.joints.len()).unwrap();
    for frame in [
        RigidTransform::from_euler_zyx(
            0.4,
            std::f64::consts::FRAC_PI_2,
            -0.3,
            [900.0, -2500.0, 40.0],
        ),
        RigidTransform::from_euler_zyx(2.0, 0.1, std::f64::consts::PI, [-1200.0, 300.0, 1800.0]),
    ] {
        let points: Vec<[f64; 3]> = c
            .points
            .iter()
            .map(|&m| frame.apply(back.apply(m)))
            .collect();
        let positions = identify_positions(
            &nominal(),
            &common::campaign_of(&c.joints, &points, &[]),
            &pairs,
            &options,
        )
        .unwrap();
        let inverse = identify_inverse(
            &nominal(),
            &common::campaign_of(&c.joints, &points, &[]),
            &options,
        )
        .unwrap();
        let distances = identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &points, &[]),
            &pairs,
            &options,
        )
        .unwrap();
        for (name, geometry) in [
            ("positions", positions.identification.geometry),
            ("inverse", inverse.geometry),
            ("two-stage", distances.geometry),
        ] {
            let (mm, deg) = worst_errors(&geometry, &truth, &options.selection);
            assert!(mm < 1e-6 && deg < 1e-6, "{name}: {mm} mm, {deg} deg");
        }
        let rotation_error = (positions.frame.rotation - frame.rotation).abs().max();
        assert!(
            rotation_error < 1e-9,
            "positions frame off by {rotation_error:e}"
        );
        let rotation_error = (inverse.frame.rotation - frame.inverse().rotation)
            .abs()
            .max();
        assert!(
            rotation_error < 1e-9,
            "inverse frame off by {rotation_error:e}"
        );
    }
}

/// The kinematics is invariant under scaling every length: a robot 2.5 (or 0.4) times the
/// Par4 reaches the scaled poses with the same joints. Both formulations must work there with
/// the same code, nothing tuned to the Par4's millimetres.
#[test]
fn robots_of_other_sizes_are_identified_the_same_way() {
    for scale in [0.4, 2.5] {
        let scaled = |g: &Geometry| {
            let mut k = g.to_vector();
            for (i, v) in k.iter_mut().enumerate() {
                if parameter_kind(i) == ParameterKind::Length {
                    *v *= scale;
                }
            }
            Geometry::from_vector(&k).unwrap()
        };
        let mut rng = common::rng(123);
        let truth = common::random_truth(&mut rng, 6.0, 0.8);
        // The noise is added before scaling: 0.01 mm on the scaled robot.
        let c = common::campaign(&mut rng, truth, 120, 0.01 / scale);
        let points: Vec<[f64; 3]> = c.points.iter().map(|p| p.map(|v| v * scale)).collect();
        let (big_nominal, big_truth) = (scaled(&nominal()), scaled(&truth));
        let options = IdentifyOptions::default();
        let pairs = PairSelection::Consecutive.pairs(c.joints.len()).unwrap();
        let two_stage = identify_distances(
            &big_nominal,
            &common::campaign_of(&c.joints, &points, &[]),
            &pairs,
            &options,
        )
        .unwrap();
        let inverse = identify_inverse(
            &big_nominal,
            &common::campaign_of(&c.joints, &points, &[]),
            &options,
        )
        .unwrap();
        assert!(two_stage.report.termination.converged());
        assert!(inverse.report.termination.converged());
        let stage = two_stage.inverse_stage.as_ref().unwrap();
        assert!(
            stage.not_used.is_none(),
            "scale {scale}: {:?}",
            stage.not_used
        );
        for (name, geometry) in [
            ("two-stage", two_stage.geometry),
            ("inverse", inverse.geometry),
        ] {
            let (mm, deg) = worst_errors(&geometry, &big_truth, &options.selection);
            assert!(
                mm < 0.2 && deg < 0.02,
                "scale {scale}, {name}: {mm} mm, {deg} deg"
            );
        }
        assert!(
            two_stage.after.rms_mm < 2.0 * 0.01 * 2f64.sqrt(),
            "scale {scale}: rms {}",
            two_stage.after.rms_mm
        );
    }
}

/// A NaN in a measurement is refused with its row when the campaign is built, before any
/// formulation (or the registration of the tracker frame) could spread it.
#[test]
fn a_non_finite_measurement_is_refused_with_its_row() {
    let mut rng = common::rng(5);
    let truth = common::random_truth(&mut rng, 2.0, 0.2);
    let mut c = common::campaign(&mut rng, truth, 30, 0.0);
    c.points[7][1] = f64::NAN;
    let error =
        par4_identify::Campaign::new(c.joints.clone(), c.points.clone()).expect_err("refused");
    assert!(
        matches!(error, IdentifyError::NonFinite { row: 7, .. }),
        "{error:?}"
    );
    let message = error.to_string();
    assert!(message.contains("row 8"), "{message}");
}

/// Campaigns sampled in the true robot's workspace, where the nominal (8 mm and 1 deg off)
/// cannot assemble some rows: the two-stage pipeline uses them all, and recovers the truth.
#[test]
fn rows_the_nominal_cannot_assemble_are_used_by_the_two_stage_pipeline() {
    let options = IdentifyOptions::default();
    let nominal_model = nominal().kinematics();
    let (mut campaigns, mut rows_out_at_nominal, mut seed) = (0, 0, 80_000);
    while campaigns < 12 {
        seed += 1;
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 8.0, 1.0);
        let c = common::campaign_over_true_workspace(&mut rng, truth, 120, 0.0);
        let out: Vec<usize> = (0..c.joints.len())
            .filter(|&k| nominal_model.fkm_cold(&c.joints[k]).is_err())
            .collect();
        if out.is_empty() {
            continue;
        }
        campaigns += 1;
        rows_out_at_nominal += out.len();
        let pairs = PairSelection::Consecutive.pairs(120).unwrap();
        let ids: Vec<Option<String>> = (0..120).map(|k| Some(format!("P{k}"))).collect();
        // The paper's nested solve from the nominal cannot follow them, and says which.
        let nested = IdentifyOptions {
            start: Start::Nominal,
            ..options.clone()
        };
        match identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &ids),
            &pairs,
            &nested,
        ) {
            Err(IdentifyError::RowFailed {
                stage: Stage::Distances,
                geometry: "the nominal geometry",
                row,
                id,
                failure,
            }) => {
                assert_eq!(row, out[0], "seed {seed}");
                assert_eq!(id, Some(format!("P{}", out[0])));
                assert!(matches!(*failure, RowFailure::Model(_)), "{failure:?}");
            }
            other => panic!("seed {seed}: expected the first unassembled row, got {other:?}"),
        }
        let r = identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &ids),
            &pairs,
            &options,
        )
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(
            r.report.termination.converged(),
            "seed {seed}: {:?}",
            r.report
        );
        assert!(r.excluded.is_empty(), "seed {seed}: {:?}", r.excluded);
        assert_eq!((r.pairs.len(), r.dropped_pairs), (pairs.len(), 0));
        assert!(r.poses.iter().all(|p| p.x.is_finite()));
        // Before: the nominal over the pairs it can evaluate, the others NaN.
        let nan_before = r
            .model_distances_before
            .iter()
            .filter(|d| d.is_nan())
            .count();
        let touching = pairs
            .iter()
            .filter(|&&(a, b)| out.contains(&a) || out.contains(&b))
            .count();
        assert_eq!(nan_before, touching, "seed {seed}");
        assert!(r.before.rms_mm.is_finite() && r.before.rms_mm > 0.1);
        let (mm, deg) = worst_errors(&r.geometry, &truth, &options.selection);
        assert!(
            mm < 1e-6 && deg < 1e-6,
            "seed {seed}: {mm} mm, {deg} deg from the truth; rms {} -> {}, {:?}, restart {:?}, stage {:?}, out {out:?}",
            r.before.rms_mm,
            r.after.rms_mm,
            r.report.termination,
            r.restart,
            r.inverse_stage
        );
    }
    println!(
        "12 campaigns with {rows_out_at_nominal} rows the nominal cannot assemble: all used, truth recovered"
    );
}

/// A row that no geometry assembles (joints no Par4 of this size can close) is left out and
/// named with its pairs; the rest still give the truth.
#[test]
fn a_row_no_geometry_assembles_is_excluded_with_its_pairs() {
    let mut rng = common::rng(81);
    let truth = common::random_truth(&mut rng, 4.0, 0.5);
    let mut c = common::campaign(&mut rng, truth, 120, 0.0);
    let impossible = par4_model::Joints([1.45, -1.45, 1.45, -1.45]);
    assert!(truth.kinematics().fkm_cold(&impossible).is_err());
    assert!(nominal().kinematics().fkm_cold(&impossible).is_err());
    c.joints[40] = impossible;
    let ids: Vec<Option<String>> = (0..120).map(|k| Some(format!("P{k}"))).collect();
    let pairs = PairSelection::All.pairs(120).unwrap();
    let options = IdentifyOptions::default();
    let r = identify_distances(
        &nominal(),
        &common::campaign_of(&c.joints, &c.points, &ids),
        &pairs,
        &options,
    )
    .expect("identification");
    assert_eq!(r.excluded.len(), 1, "{:?}", r.excluded);
    assert_eq!(r.excluded[0].index, 40);
    assert_eq!(r.excluded[0].id.as_deref(), Some("P40"));
    assert!(
        r.excluded[0].reason.contains("neither the nominal"),
        "{}",
        r.excluded[0].reason
    );
    assert_eq!(r.dropped_pairs, 119);
    assert_eq!(r.pairs.len(), pairs.len() - 119);
    assert!(r.pairs.iter().all(|&(a, b)| a != 40 && b != 40));
    assert!(r.poses[40].x.is_nan() && r.poses[39].x.is_finite());
    let stage = r.inverse_stage.as_ref().expect("two stages");
    assert_eq!(stage.excluded.len(), 1);
    assert_eq!(stage.excluded[0].index, 40);
    let (mm, deg) = worst_errors(&r.geometry, &truth, &options.selection);
    assert!(mm < 1e-6 && deg < 1e-6, "{mm} mm, {deg} deg");
}

/// Noisy campaigns over the true workspace, +-8 mm / +-1 deg (seeds 50 850 to 50 869 of the
/// `convergence` example with `PAR4_SAMPLING=true-workspace`). Before the cold FKM's
/// continuation accepted only steps that Newton corrects little, the restart was kept in
/// 50 863 (the inverse stage converged to a wrong minimum, every theta about 0.78 times the
/// true one); the campaigns' points are the true robot's cold FKM, and with the fixed
/// continuation a restart is tried in 50 860 instead: the nested solve over the rows the
/// nominal assembles starts the distance solve again. The restart was kept until the cold
/// FKM's continuation was made cheaper, which moved the start poses in their last digits; since
/// then the first solve is kept. Both end on the same optimum (a debugging print, not kept,
/// showed rms 0.0088599078834 mm either way and the first solve's sum of squares moving from
/// 0.0047098780622079 to 0.0047098780621864), so which one is kept is a matter of the last
/// digits: the test asks that the restart be tried.
#[test]
fn far_starts_over_the_true_workspace_reach_the_noise_level() {
    let sigma = 0.015 / 3f64.sqrt();
    let options = IdentifyOptions::default();
    let pairs = PairSelection::Consecutive.pairs(120).unwrap();
    let (mut restarts_tried, mut restarts_kept) = (Vec::new(), Vec::new());
    for seed in 50_850..50_870 {
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 8.0, 1.0);
        let c = common::campaign_over_true_workspace(&mut rng, truth, 120, sigma);
        let r = identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &pairs,
            &options,
        )
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(
            r.report.termination.converged(),
            "seed {seed}: {:?}",
            r.report
        );
        assert!(
            r.after.rms_mm < 2.0 * sigma * 2f64.sqrt(),
            "seed {seed}: rms {} mm, restart {:?}",
            r.after.rms_mm,
            r.restart
        );
        let (mm, deg) = worst_errors(&r.geometry, &truth, &options.selection);
        assert!(mm < 0.5 && deg < 0.05, "seed {seed}: {mm} mm, {deg} deg");
        if let Some(restart) = &r.restart {
            restarts_tried.push(seed);
            if restart.kept_restart {
                restarts_kept.push(seed);
            }
        }
    }
    println!(
        "20 of 20 at the noise level; restarts tried in {restarts_tried:?}, kept in {restarts_kept:?}"
    );
    assert!(restarts_tried.contains(&50_860), "{restarts_tried:?}");
}

/// The streamed normal equations take the same route through a campaign with rows the nominal
/// cannot assemble: the same rows, the same optimum as the dense Jacobian.
#[test]
fn streamed_and_dense_agree_on_rows_the_nominal_cannot_assemble() {
    let nominal_model = nominal().kinematics();
    let mut seed = 80_100;
    let c = loop {
        seed += 1;
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 8.0, 1.0);
        let c = common::campaign_over_true_workspace(&mut rng, truth, 120, 0.005);
        if c.joints.iter().any(|q| nominal_model.fkm_cold(q).is_err()) {
            break c;
        }
    };
    let pairs = PairSelection::All.pairs(120).unwrap();
    let run = |distance_solver| {
        let options = IdentifyOptions {
            distance_solver,
            ..IdentifyOptions::default()
        };
        identify_distances(
            &nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &pairs,
            &options,
        )
        .unwrap_or_else(|e| panic!("seed {seed}, {distance_solver:?}: {e}"))
    };
    let (dense, streamed) = (run(DistanceSolver::Dense), run(DistanceSolver::Streamed));
    for r in [&dense, &streamed] {
        assert!(
            r.report.termination.converged(),
            "seed {seed}: {:?}",
            r.report
        );
        assert!(r.excluded.is_empty(), "seed {seed}: {:?}", r.excluded);
        assert_eq!(r.pairs.len(), pairs.len());
        assert!(r.model_distances_before.iter().any(|d| d.is_nan()));
    }
    let (a, b) = (dense.geometry.to_vector(), streamed.geometry.to_vector());
    let spread = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0_f64, f64::max);
    assert!(
        spread < 1e-6,
        "seed {seed}: dense and streamed differ by {spread:e}"
    );
    assert!((dense.before.rms_mm - streamed.before.rms_mm).abs() < 1e-9 * dense.before.rms_mm);
}

/// The inverse formulation alone (`mode = "ikm"`) on the same kind of campaign: every row used,
/// the truth recovered, and the distances before NaN only where the nominal has no pose.
#[test]
fn ikm_mode_uses_rows_the_nominal_cannot_assemble() {
    let nominal_model = nominal().kinematics();
    let mut seed = 80_200;
    let (c, truth, out) = loop {
        seed += 1;
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 8.0, 1.0);
        let c = common::campaign_over_true_workspace(&mut rng, truth, 120, 0.0);
        let out: Vec<usize> = (0..120)
            .filter(|&k| nominal_model.fkm_cold(&c.joints[k]).is_err())
            .collect();
        if !out.is_empty() {
            break (c, truth, out);
        }
    };
    let pairs = PairSelection::Consecutive.pairs(120).unwrap();
    let options = IdentifyOptions::default();
    let r = identify_ikm(
        &nominal(),
        &common::campaign_of(&c.joints, &c.points, &[]),
        &pairs,
        &options,
    )
    .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    assert!(
        r.inverse.excluded.is_empty(),
        "seed {seed}: {:?}",
        r.inverse.excluded
    );
    assert_eq!(r.inverse.used_rows.len(), 120);
    let id = &r.identification;
    assert!(id.excluded.is_empty() && id.dropped_pairs == 0);
    let touching = pairs
        .iter()
        .filter(|&&(a, b)| out.contains(&a) || out.contains(&b))
        .count();
    let nan_before = id
        .model_distances_before
        .iter()
        .filter(|d| d.is_nan())
        .count();
    assert_eq!(nan_before, touching, "seed {seed}");
    assert!(id.before.rms_mm.is_finite() && id.after.rms_mm < 1e-6);
    let (mm, deg) = worst_errors(&id.geometry, &truth, &options.selection);
    assert!(mm < 1e-6 && deg < 1e-6, "seed {seed}: {mm} mm, {deg} deg");
}
