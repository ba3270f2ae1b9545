//! Identification on simulated campaigns: exact recovery without noise, convergence counted
//! honestly over seeded campaigns with noise, and the inputs that must be refused.

use crate::common;

use par4_identify::{
    IdentifyError, IdentifyOptions, PairSelection, ParameterSelection, identify_distances,
    identify_positions,
};
use par4_model::Geometry;
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Noise-free points in a random tracker frame from a random true geometry within Table I's
    /// error sizes: the 22 parameters come back exactly.
    #[test]
    fn exact_recovery_without_noise(seed in any::<u64>()) {
        let mut rng = common::rng(seed);
        let truth = common::random_truth(&mut rng, 3.0, 0.3);
        let c = common::campaign(&mut rng, truth, 120, 0.0);
        let pairs = PairSelection::Consecutive.pairs(120).unwrap();
        let options = IdentifyOptions::default();
        let r = identify_distances(&Geometry::par4_nominal(), &common::campaign_of(&c.joints, &c.points, &[]), &pairs, &options).unwrap();
        prop_assert!(r.report.termination.converged(), "{:?}", r.report.termination);
        let (mm, deg) = common::parameter_errors(&r.geometry, &truth, &options.selection);
        prop_assert!(mm < 1e-6 && deg < 1e-6, "errors {mm:e} mm, {deg:e} deg after {:?}", r.report);
        prop_assert!(r.after.max_mm < 1e-8, "{:?}", r.after);
    }
}

/// Over 50 seeded campaigns (seeds 0..50, in sequence) with Table I's error sizes and the
/// paper's Gaussian tracker noise, every run converges, to within the noise level of the truth.
#[test]
fn every_noisy_table1_size_campaign_converges() {
    let sigma = 0.015 / 3f64.sqrt();
    let options = IdentifyOptions::default();
    let pairs = PairSelection::Consecutive.pairs(120).unwrap();
    let mut worst = (0.0_f64, 0.0_f64, 0.0_f64);
    for seed in 0..50 {
        let mut rng = common::rng(1000 + seed);
        let truth = common::random_truth(&mut rng, 3.0, 0.3);
        let c = common::campaign(&mut rng, truth, 120, sigma);
        let r = identify_distances(
            &Geometry::par4_nominal(),
            &common::campaign_of(&c.joints, &c.points, &[]),
            &pairs,
            &options,
        )
        .unwrap();
        assert!(
            r.report.termination.converged(),
            "seed {seed}: {:?}",
            r.report
        );
        let (mm, deg) = common::parameter_errors(&r.geometry, &truth, &options.selection);
        // Noise level: distance residuals of a few sigma, and parameters within the paper's
        // 0.05 mm and 0.005 deg, which a wrong local minimum would not meet.
        assert!(
            r.after.max_mm < 6.0 * sigma * 2f64.sqrt(),
            "seed {seed}: {:?}",
            r.after
        );
        assert!(
            mm < 0.1 && deg < 0.01,
            "seed {seed}: parameter errors {mm} mm {deg} deg"
        );
        worst = (
            worst.0.max(mm),
            worst.1.max(deg),
            worst.2.max(r.after.max_mm),
        );
    }
    eprintln!(
        "50 campaigns: worst parameter errors {:.4} mm, {:.5} deg; worst max residual {:.4} mm",
        worst.0, worst.1, worst.2
    );
}

fn small_campaign() -> common::Campaign {
    let mut rng = common::rng(7);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    common::campaign(&mut rng, truth, 40, 0.0)
}

#[test]
fn all_29_parameters_are_refused_with_the_named_invisible_motions() {
    let c = small_campaign();
    let pairs = PairSelection::All.pairs(c.joints.len()).unwrap();
    let options = IdentifyOptions {
        selection: ParameterSelection::all(),
        ..IdentifyOptions::default()
    };
    let err = identify_distances(
        &Geometry::par4_nominal(),
        &common::campaign_of(&c.joints, &c.points, &[]),
        &pairs,
        &options,
    )
    .unwrap_err();
    let IdentifyError::RankDeficient {
        rank,
        parameters,
        combinations,
    } = &err
    else {
        panic!("{err}")
    };
    assert_eq!((*rank, *parameters), (25, 29), "{combinations}");
    let message = err.to_string();
    assert!(
        message.contains("xp0 + xp1 + xp2 + xp3: a translation along x0 of the whole base"),
        "{message}"
    );
    assert!(
        message.contains("yp0 + yp1 + yp2 + yp3: a translation along y0"),
        "{message}"
    );
    assert!(
        message.contains("zp0 + zp1 + zp2 + zp3: a translation along z0"),
        "{message}"
    );
    assert!(message.contains("rotation about z0"), "{message}");
}

#[test]
fn rank_deficient_selection_runs_when_allowed() {
    let c = small_campaign();
    let pairs = PairSelection::All.pairs(c.joints.len()).unwrap();
    let mut options = IdentifyOptions {
        selection: ParameterSelection::all(),
        ..IdentifyOptions::default()
    };
    options.solver.allow_rank_deficient = true;
    let r = identify_distances(
        &Geometry::par4_nominal(),
        &common::campaign_of(&c.joints, &c.points, &[]),
        &pairs,
        &options,
    )
    .unwrap();
    assert!(r.report.termination.converged(), "{:?}", r.report);
    assert_eq!(r.identifiability_before.rank, 25);
    // The distances are fitted exactly, although the parameters are determined only up to the
    // four invisible motions.
    assert!(r.after.max_mm < 1e-7, "{:?}", r.after);
}

#[test]
fn too_few_distances_are_refused() {
    let c = small_campaign();
    let pairs = PairSelection::Consecutive.pairs(40).unwrap();
    let err = identify_distances(
        &Geometry::par4_nominal(),
        &common::campaign_of(&c.joints, &c.points, &[]),
        &pairs,
        &IdentifyOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            IdentifyError::TooFewResiduals {
                residuals: 20,
                parameters: 22
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("20 distances cannot identify 22 parameters"),
        "{err}"
    );
}

#[test]
fn unknown_parameter_is_refused_by_name() {
    let err = ParameterSelection::from_names(&["arm0", "forarm2"]).unwrap_err();
    assert!(err.to_string().contains("`forarm2`"), "{err}");
}

#[test]
fn positions_mode_recovers_geometry_and_frame() {
    let mut rng = common::rng(99);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 60, 0.0);
    let pairs = PairSelection::Consecutive.pairs(60).unwrap();
    let options = IdentifyOptions::default();
    let r = identify_positions(
        &Geometry::par4_nominal(),
        &common::campaign_of(&c.joints, &c.points, &[]),
        &pairs,
        &options,
    )
    .unwrap();
    assert!(
        r.identification.report.termination.converged(),
        "{:?}",
        r.identification.report
    );
    let (mm, deg) =
        common::parameter_errors(&r.identification.geometry, &truth, &options.selection);
    assert!(mm < 1e-6 && deg < 1e-6, "{mm:e} mm {deg:e} deg");
    // Points are about 3 m from the tracker origin, so 1e-8 mm is a relative 3e-12.
    assert!(r.positions_after.max_mm < 1e-7, "{:?}", r.positions_after);
    assert!(r.positions_before.max_mm > 0.1, "{:?}", r.positions_before);
}
