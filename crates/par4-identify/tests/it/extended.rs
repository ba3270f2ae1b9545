//! The extended model (tilted motor axes) in every formulation: the analytic Jacobians over
//! the tilts against finite differences, the streamed sums against the dense Jacobian, the
//! reference campaign with tilted axes identified both ways, and the model selection.

use crate::common;

use std::path::PathBuf;

use faer::Mat;
use par4_identify::{
    Campaign, CsvFormat, DistanceProblem, IdentifyOptions, LeastSquaresProblem, ModelKind,
    ModelSelectionOptions, NormalEquationsProblem, PairSelection, ParameterSelection,
    StreamedDistanceProblem, cold_poses, identify, point_noise_std, read_measurements,
    select_model,
};
use par4_model::{Geometry, ParameterKind, parameter_kind};
use proptest::prelude::*;
use rand::RngExt;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

/// A random truth of Table-I-sized errors with tilts of up to `tilt_deg`, opposite chains
/// alike (no rigid part) when `opposite_alike`.
fn tilted_truth(seed: u64, tilt_deg: f64, opposite_alike: bool) -> Geometry {
    let mut rng = common::rng(seed);
    let mut truth = common::random_truth(&mut rng, 2.0, 0.2);
    for i in 0..4 {
        truth.chains[i].tilt = tilt_deg.to_radians() * rng.random_range(-1.0..1.0);
    }
    if opposite_alike {
        truth.chains[2].tilt = truth.chains[0].tilt;
        truth.chains[3].tilt = truth.chains[1].tilt;
    }
    truth
}

/// The selections the tests use: the extended model (tied pairs) and four free tilts with
/// every other parameter of K but P0 (alphas included).
fn selections() -> [ParameterSelection; 2] {
    let free: Vec<String> = par4_model::EXTENDED_PARAMETER_NAMES
        .iter()
        .filter(|n| !["xp0", "yp0", "zp0"].contains(n))
        .map(|n| (*n).to_owned())
        .collect();
    [
        ParameterSelection::extended_default(),
        ParameterSelection::from_names(&free).unwrap(),
    ]
}

fn step_for(index: usize) -> f64 {
    match parameter_kind(index) {
        ParameterKind::Length => 1e-4,
        ParameterKind::Angle => 1e-6,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    /// dr/dK of the distances over the tilts (tied pairs and free) against central differences.
    #[test]
    fn extended_distance_jacobian_matches_finite_differences(
        seed in any::<u64>(), all_pairs in any::<bool>(), free in any::<bool>()
    ) {
        let truth = tilted_truth(seed, 1.0, !free);
        let mut rng = common::rng(seed ^ 0x5eed);
        let c = common::campaign(&mut rng, truth, 24, 0.01);
        let selection = selections()[usize::from(free)].clone();
        let pairs = if all_pairs { PairSelection::All } else { PairSelection::Consecutive }.pairs(24).unwrap();
        let measured = c.measured();
        let start = cold_poses(&truth, &measured).unwrap();
        let mut problem = DistanceProblem::new(&truth, &selection, &measured, start, &pairs);
        let x0 = selection.extract(&truth);
        let m = pairs.len();
        let mut r = vec![0.0; m];
        problem.residuals(&x0, &mut r).unwrap();
        let mut jacobian = Mat::<f64>::zeros(m, x0.len());
        problem.jacobian(&x0, jacobian.as_mut()).unwrap();
        for (col, &index) in selection.indices().iter().enumerate() {
            let step = step_for(index);
            let mut eval = |delta: f64| {
                let mut x = x0.clone();
                x[col] += delta;
                let mut out = vec![0.0; m];
                problem.residuals(&x, &mut out).unwrap();
                out
            };
            let (plus, minus) = (eval(step), eval(-step));
            for k in 0..m {
                let fd = (plus[k] - minus[k]) / (2.0 * step);
                let analytic = jacobian[(k, col)];
                let tolerance = 1e-6 * analytic.abs().max(1.0) + 4e-10 / step;
                prop_assert!((fd - analytic).abs() <= tolerance,
                    "pair {k}, {}: {analytic} vs {fd}", selection.names()[col]);
            }
        }
    }

    /// The streamed normal equations over the tilts equal J^T J and J^T r of the dense problem.
    #[test]
    fn extended_streamed_sums_equal_the_dense_ones(seed in any::<u64>(), free in any::<bool>()) {
        let truth = tilted_truth(seed, 0.5, !free);
        let mut rng = common::rng(seed ^ 0xabc);
        let c = common::campaign(&mut rng, truth, 20, 0.01);
        let selection = selections()[usize::from(free)].clone();
        let pairs = PairSelection::All.pairs(20).unwrap();
        let measured = c.measured();
        let start = cold_poses(&truth, &measured).unwrap();
        let mut dense = DistanceProblem::new(&truth, &selection, &measured, start.clone(), &pairs);
        let mut streamed = StreamedDistanceProblem::new(&truth, &selection, &measured, start, &pairs);
        let x = selection.extract(&truth);
        let (m, n) = (pairs.len(), x.len());
        let mut r = vec![0.0; m];
        dense.residuals(&x, &mut r).unwrap();
        let mut j = Mat::<f64>::zeros(m, n);
        dense.jacobian(&x, j.as_mut()).unwrap();
        let mut jtj = Mat::<f64>::zeros(n, n);
        let mut jtr = vec![0.0; n];
        streamed.sum_of_squares(&x).unwrap();
        let ss = streamed.normal_equations(&x, jtj.as_mut(), &mut jtr).unwrap();
        let dense_ss: f64 = r.iter().map(|v| v * v).sum();
        prop_assert!((ss - dense_ss).abs() <= 1e-9 * dense_ss.max(1e-12));
        let scale = (0..n).map(|a| (0..m).map(|k| j[(k, a)].powi(2)).sum::<f64>()).fold(0.0, f64::max);
        for a in 0..n {
            let g: f64 = (0..m).map(|k| j[(k, a)] * r[k]).sum();
            prop_assert!((jtr[a] - g).abs() <= 1e-9 * scale.sqrt() * dense_ss.sqrt().max(1e-9));
            for b in 0..n {
                let h: f64 = (0..m).map(|k| j[(k, a)] * j[(k, b)]).sum();
                prop_assert!((jtj[(a, b)] - h).abs() <= 1e-9 * scale, "({a}, {b}): {} vs {h}", jtj[(a, b)]);
            }
        }
    }
}

/// fixtures/reference/tilt/campaign: 120 points of a robot with tilted axes (truth
/// tilts -0.119, 0.102, -0.119, 0.102 deg, noise 0.015/sqrt(3) mm per coordinate).
fn tilt_campaign() -> (Geometry, Geometry, Campaign) {
    let nominal = Geometry::load(fixtures().join("par4_nominal.toml")).unwrap();
    let truth = Geometry::load(fixtures().join("reference/tilt/campaign/true.toml")).unwrap();
    let data = read_measurements(
        &fixtures().join("reference/tilt/campaign/points.csv"),
        &CsvFormat::default(),
    )
    .unwrap();
    (nominal, truth, Campaign::from_measurements(&data).unwrap())
}

#[test]
fn the_tilted_reference_campaign_is_identified_both_ways() {
    let (nominal, truth, campaign) = tilt_campaign();
    assert_eq!(campaign.len(), 120);
    for (pairs, tilt_tolerance_deg) in [
        (PairSelection::All, 0.008),
        (PairSelection::Consecutive, 0.03),
    ] {
        let pairs = pairs.pairs(campaign.len()).unwrap();
        let paper = identify(&nominal, &campaign, &pairs, &IdentifyOptions::default())
            .unwrap()
            .identification;
        let extended_options = IdentifyOptions {
            selection: ParameterSelection::extended_default(),
            ..IdentifyOptions::default()
        };
        let extended = identify(&nominal, &campaign, &pairs, &extended_options)
            .unwrap()
            .identification;
        assert!(paper.report.termination.converged() && extended.report.termination.converged());
        println!(
            "{} pairs: paper rms {:.4} max {:.4} mm; extended rms {:.4} max {:.4} mm",
            pairs.len(),
            paper.after.rms_mm,
            paper.after.max_mm,
            extended.after.rms_mm,
            extended.after.max_mm
        );
        // The paper's model cannot follow the tilts: far above the noise (the reference data
        // states rms 0.22 mm, max 1.12 mm with all pairs); the extended model reaches the noise
        // (a distance carries sqrt(2) 0.015/sqrt(3) = 0.0122 mm).
        assert!(paper.after.rms_mm > 0.1, "{}", paper.after.rms_mm);
        assert!(extended.after.rms_mm < 0.016, "{}", extended.after.rms_mm);
        let tilts = extended.geometry.tilts();
        let names = extended.selection.names();
        // The std of the points' noise (the reference data's 0.015/sqrt(3) mm): with all pairs
        // the distances share points, and the residual-based std of `uncertainty` is too small.
        let propagated = point_noise_std(&extended, &campaign, 0.015 / 3f64.sqrt()).unwrap();
        for (chain, name) in [(0, "tilt02"), (1, "tilt13")] {
            let column = names.iter().position(|n| *n == name).unwrap();
            let std = propagated[column].to_degrees();
            let residual_std = extended.uncertainty.std[column].to_degrees();
            let error = (tilts[chain] - truth.chains[chain].tilt).to_degrees();
            println!(
                "{name}: error {error:+.5} deg, std from the points' noise {std:.5} deg, \
                 from the residuals as independent {residual_std:.5} deg"
            );
            assert!(
                error.abs() < 3.0 * std,
                "{name}: {error} deg against std {std}"
            );
            assert!(std < tilt_tolerance_deg / 3.0, "{name}: std {std} deg");
            assert_eq!(tilts[chain], tilts[chain + 2], "tied pairs set both tilts");
        }
    }
}

#[test]
fn auto_chooses_the_extended_model_on_the_tilted_reference_campaign() {
    let (nominal, _, campaign) = tilt_campaign();
    let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
    let options = ModelSelectionOptions {
        noise_mm: Some(0.015 / 3f64.sqrt()),
        ..ModelSelectionOptions::default()
    };
    let selection = select_model(
        &nominal,
        &campaign,
        &pairs,
        &IdentifyOptions::default(),
        &options,
        None,
    )
    .unwrap();
    println!("{}", selection.reason);
    assert_eq!(selection.chosen, ModelKind::Extended);
    let [paper, extended] = &selection.candidates[..] else {
        panic!("two candidates")
    };
    assert!(extended.p_value.unwrap() < 1e-6);
    assert!(
        extended.cross_validation.prediction.stats.rms_mm
            < paper.cross_validation.prediction.stats.rms_mm
    );
    // The held-out distances of the extended model are at the noise of a distance.
    assert!(extended.cross_validation.prediction.stats.rms_mm < 0.02);
    let (m, n) = (paper.residual_count as f64, paper.parameters as f64);
    let expected = 0.015 / 3f64.sqrt() * (2.0 * (m - n) / m).sqrt();
    assert!((paper.expected_rms_mm.unwrap() - expected).abs() < 1e-15);
    // The extended model's residual is at that level, the paper's far above it.
    assert!(extended.identified.identification.after.rms_mm < 1.5 * expected);
    assert!(paper.identified.identification.after.rms_mm > 5.0 * expected);
}

#[test]
fn alphas_are_identifiable_with_p0_and_alpha0_fixed() {
    let (nominal, _, campaign) = tilt_campaign();
    let pairs = PairSelection::All.pairs(campaign.len()).unwrap();
    let mut names: Vec<&str> = ParameterSelection::extended_default().names();
    // All four alphas with P0 fixed: the rotation of the whole base about the vertical
    // through P0 is unseen, and named.
    names.extend(["alpha0", "alpha1", "alpha2", "alpha3"]);
    let all_four = IdentifyOptions {
        selection: ParameterSelection::from_names(&names).unwrap(),
        ..IdentifyOptions::default()
    };
    let message = identify(&nominal, &campaign, &pairs, &all_four)
        .unwrap_err()
        .to_string();
    println!("{message}");
    assert!(
        message.contains("rotation about z0") && message.contains("alpha0"),
        "{message}"
    );
    names.retain(|n| *n != "alpha0");
    let options = IdentifyOptions {
        selection: ParameterSelection::from_names(&names).unwrap(),
        ..IdentifyOptions::default()
    };
    // A rank-deficient selection would be refused here.
    let found = identify(&nominal, &campaign, &pairs, &options)
        .unwrap()
        .identification;
    assert!(found.report.termination.converged());
    let n = found.selection.len();
    assert_eq!(found.identifiability_after.rank, n);
    println!(
        "22 + tilt02, tilt13 + alpha1..alpha3, all pairs: condition number {:.3e}",
        found.identifiability_after.condition_number
    );
    let propagated = point_noise_std(&found, &campaign, 0.015 / 3f64.sqrt()).unwrap();
    for (column, name) in found.selection.names().iter().enumerate() {
        if name.starts_with("alpha") || name.starts_with("tilt") {
            println!("{name}: std {:.5} deg", propagated[column].to_degrees());
        }
    }
    // The truth's alphas are the nominal's: the estimates stay within 4 std of them.
    for (column, name) in found.selection.names().iter().enumerate() {
        if let Some(chain) = name.strip_prefix("alpha") {
            let chain: usize = chain.parse().unwrap();
            let error = found.geometry.chains[chain].alpha - nominal.chains[chain].alpha;
            assert!(
                error.abs() < 4.0 * propagated[column],
                "{name}: {} deg",
                error.to_degrees()
            );
        }
    }
}

#[test]
fn free_tilts_are_named_when_the_selection_is_rank_deficient() {
    // All 29 of K and the four tilts: the rigid motions of the base are unseen, and they are
    // named without the tilts (a tilt is about u_i, which turns with alpha_i).
    let (nominal, _, campaign) = tilt_campaign();
    let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
    let options = IdentifyOptions {
        selection: ParameterSelection::from_names(&par4_model::EXTENDED_PARAMETER_NAMES).unwrap(),
        ..IdentifyOptions::default()
    };
    let err = identify(&nominal, &campaign, &pairs, &options).unwrap_err();
    let message = err.to_string();
    println!("{message}");
    assert!(message.contains("rank-deficient"), "{message}");
    assert!(message.contains("rotation about z0"), "{message}");
    assert!(message.contains("translation along z0"), "{message}");
}

/// The std for a known noise (`point_noise_std`, which the model selection's Wald test uses)
/// and the std the identification reports (the same sandwich at the noise its residuals imply)
/// are one computation: at the reported noise they agree to rounding, dense and streamed, for
/// all pairs and for consecutive pairs.
#[test]
fn the_std_for_a_known_noise_is_the_reported_one_rescaled() {
    let (nominal, _, campaign) = tilt_campaign();
    for pairs in [PairSelection::All, PairSelection::Consecutive] {
        let pairs = pairs.pairs(campaign.len()).unwrap();
        for distance_solver in [
            par4_identify::DistanceSolver::Dense,
            par4_identify::DistanceSolver::Streamed,
        ] {
            let options = IdentifyOptions {
                selection: ParameterSelection::extended_default(),
                distance_solver,
                ..IdentifyOptions::default()
            };
            let found = identify(&nominal, &campaign, &pairs, &options)
                .unwrap()
                .identification;
            let noise = found.uncertainty.point_noise_mm.unwrap();
            let propagated = point_noise_std(&found, &campaign, noise).unwrap();
            let mut worst = 0.0_f64;
            for (a, b) in propagated.iter().zip(&found.uncertainty.std) {
                worst = worst.max((a / b - 1.0).abs());
            }
            println!(
                "{} pairs, {distance_solver:?}: point noise {noise:.6} mm, largest relative \
                 difference of the std {worst:.2e}",
                pairs.len()
            );
            assert!(worst < 1e-6, "{worst}");
        }
    }
}
