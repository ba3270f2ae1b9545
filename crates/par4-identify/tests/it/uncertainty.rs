//! The reported standard deviations are honest: over simulated campaigns (random true
//! geometry, random tracker frame, Gaussian tracker noise), the errors of the estimates divided
//! by the reported standard deviations have a spread of about 1 for every formulation and pair
//! selection, and the estimated point noise is the simulated one.

use crate::common;

use par4_identify::{Formulation, IdentifyOptions, PairSelection, identify, identify_distances};
use par4_model::Geometry;

/// The paper's tracker noise: 0.015 / sqrt(3) mm per coordinate.
const SIGMA: f64 = 0.015 / 1.732_050_807_568_877_2;
const CAMPAIGNS: u64 = 50;
const POINTS: usize = 120;

/// 1.4826 times the median absolute deviation from the median: the standard deviation of a
/// normal sample, robust to the few large ratios of a badly conditioned parameter.
fn robust_spread(values: &mut [f64]) -> f64 {
    let median = |v: &mut [f64]| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let m = median(values);
    let mut deviations: Vec<f64> = values.iter().map(|v| (v - m).abs()).collect();
    1.4826 * median(&mut deviations)
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

#[test]
fn reported_standard_deviations_match_the_spread_of_the_errors() {
    let nominal = Geometry::par4_nominal();
    let labels = [
        "distances, all pairs",
        "distances, consecutive pairs",
        "positions, all pairs",
        "positions, consecutive pairs",
        "ikm, all pairs",
        "ikm, consecutive pairs",
    ];
    let mut ratios: Vec<Vec<f64>> = vec![Vec::new(); labels.len()];
    let mut noise: Vec<Vec<f64>> = vec![Vec::new(); labels.len()];
    for seed in 0..CAMPAIGNS {
        let mut rng = common::rng(9000 + seed);
        let truth = common::random_truth(&mut rng, 3.0, 0.3);
        let c = common::campaign(&mut rng, truth, POINTS, SIGMA);
        let campaign = c.measured();
        let truth = truth.to_vector();
        for (p, selection) in [PairSelection::All, PairSelection::Consecutive]
            .into_iter()
            .enumerate()
        {
            let pairs = selection.pairs(campaign.len()).unwrap();
            for (f, formulation) in [
                Formulation::Distances,
                Formulation::Positions,
                Formulation::Ikm,
            ]
            .into_iter()
            .enumerate()
            {
                let options = IdentifyOptions {
                    formulation,
                    ..IdentifyOptions::default()
                };
                let found = identify(&nominal, &campaign, &pairs, &options)
                    .unwrap_or_else(|e| panic!("seed {seed}, {}: {e}", labels[2 * f + p]))
                    .identification;
                assert!(
                    found.report.termination.converged(),
                    "seed {seed}, {}: {}",
                    labels[2 * f + p],
                    found.report.termination.describe()
                );
                let identified = found.geometry.to_vector();
                for (j, &i) in options.selection.indices().iter().enumerate() {
                    let std = found.uncertainty.std[j];
                    assert!(std > 0.0 && std.is_finite(), "seed {seed}: std {std}");
                    ratios[2 * f + p].push((identified[i] - truth[i]) / std);
                }
                noise[2 * f + p].push(found.uncertainty.point_noise_mm.unwrap() / SIGMA);
            }
        }
    }
    for ((label, ratios), noise) in labels.iter().zip(&mut ratios).zip(&mut noise) {
        let spread = robust_spread(ratios);
        let noise = median(noise);
        println!(
            "{label}: spread of error / std {spread:.3}, estimated / true point noise {noise:.3}"
        );
        assert!((0.8..=1.25).contains(&spread), "{label}: spread {spread}");
        assert!(
            (0.9..=1.1).contains(&noise),
            "{label}: point noise ratio {noise}"
        );
    }
}

/// For consecutive pairs every point is in one distance, the distances are independent, and
/// the sandwich is the classical sigma^2 (J^T J)^-1 with sigma^2 = RSS / (m - n).
#[test]
fn disjoint_pairs_give_the_classical_covariance() {
    let mut rng = common::rng(4242);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 120, SIGMA);
    let campaign = c.measured();
    let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
    let found = identify_distances(
        &Geometry::par4_nominal(),
        &campaign,
        &pairs,
        &IdentifyOptions::default(),
    )
    .unwrap();
    let u = &found.uncertainty;
    let sigma = u.sigma.unwrap();
    // sigma_d^2 = 2 s_p^2 for a distance between two independent points.
    let point = u.point_noise_mm.unwrap();
    assert!(
        ((2.0f64.sqrt() * point - sigma) / sigma).abs() < 1e-9,
        "point noise {point} against residual sigma {sigma}"
    );
    println!("residual sigma {sigma:.6} mm, point noise {point:.6} mm");
}

/// The covariance predicted before measuring (at the true geometry, for the true poses and the
/// tracker noise) is the spread of the errors over repeated measurements of those poses: over
/// 50 noise draws, the ratio of the errors' standard deviation to the predicted standard
/// deviation has a median within 25 % of 1, all pairs and consecutive.
#[test]
fn predicted_standard_deviations_match_repeated_measurements() {
    let mut rng = common::rng(777);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 60, 0.0);
    let model = truth.kinematics();
    let poses: Vec<_> = c
        .joints
        .iter()
        .map(|q| model.fkm_cold(q).unwrap())
        .collect();
    let options = IdentifyOptions::default();
    let selection = &options.selection;
    let truth_vector = truth.to_vector();
    for pair_selection in [PairSelection::All, PairSelection::Consecutive] {
        let pairs = pair_selection.pairs(c.joints.len()).unwrap();
        let predicted = par4_identify::predict_distance_uncertainty(
            &truth, selection, &c.joints, &poses, &pairs, SIGMA,
        )
        .unwrap();
        let mut errors = vec![Vec::new(); selection.len()];
        for draw in 0..50 {
            let mut noise_rng = common::rng(10_000 + draw);
            let points: Vec<[f64; 3]> = c
                .points
                .iter()
                .map(|p| {
                    let mut p = *p;
                    for v in &mut p {
                        *v += SIGMA * normal(&mut noise_rng);
                    }
                    p
                })
                .collect();
            let campaign = common::campaign_of(&c.joints, &points, &[]);
            let found =
                identify_distances(&Geometry::par4_nominal(), &campaign, &pairs, &options).unwrap();
            let identified = found.geometry.to_vector();
            for (j, &i) in selection.indices().iter().enumerate() {
                errors[j].push(identified[i] - truth_vector[i]);
            }
        }
        let mut ratios: Vec<f64> = errors
            .iter()
            .zip(&predicted.std)
            .map(|(e, s)| {
                let mean = e.iter().sum::<f64>() / e.len() as f64;
                let var = e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (e.len() - 1) as f64;
                var.sqrt() / s
            })
            .collect();
        let ratio = median(&mut ratios);
        println!("{pair_selection:?}: median Monte Carlo / predicted std {ratio:.3}");
        assert!(
            (0.75..=1.25).contains(&ratio),
            "{pair_selection:?}: {ratio}"
        );
    }
}

/// A standard normal draw (Box-Muller).
fn normal(rng: &mut rand_chacha::ChaCha8Rng) -> f64 {
    use rand::RngExt;
    let (u, v): (f64, f64) = (rng.random(), rng.random());
    (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}
