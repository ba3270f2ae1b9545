//! Identification of the defects of the forearm parallelograms (the measured point is the
//! reflector of par4-model's `ParallelogramKinematics`): the Jacobian columns of the defects
//! against finite differences, the paper's path unchanged by a perfect `[parallelogram]`
//! section, the invisible combinations named and refused, and simulated robots with defects
//! identified with the paper's 22 parameters and the visible defects.

use std::path::PathBuf;

use crate::common;

use faer::Mat;
use par4_identify::{
    Campaign, DistanceProblem, IdentifyError, IdentifyOptions, LeastSquaresProblem,
    NormalEquationsProblem, OutlierHandling, OutlierOptions, PairSelection, ParameterSelection,
    StreamedDistanceProblem, analyse_identifiability, cold_poses, identify, identify_distances,
    identify_positions, selectable_parameter_kind,
};
use par4_model::{
    Geometry, Joints, PARALLELOGRAM_PARAMETER_COUNT, PARALLELOGRAM_PARAMETER_NAMES,
    ParallelogramGeometry, ParameterKind, Pose, WorkspaceLimits, parallelogram_parameter_kind,
};
use proptest::prelude::*;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// The noise of the tracker per coordinate: 0.015/sqrt(3) mm, as in the paper's simulation.
const NOISE_MM: f64 = 0.015 / 1.732_050_807_568_877_2;

/// The parallelograms of `fixtures/parallelogram/defects.toml` (spacings, plate joints and
/// reflector as there) with every defect zero.
fn perfect_fixture_parallelograms() -> ParallelogramGeometry {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/parallelogram/defects.toml");
    let fixture = Geometry::load(path).expect("the fixture loads");
    fixture
        .parallelogram
        .expect("the fixture has a [parallelogram] section")
        .with_defect_vector(&[0.0; PARALLELOGRAM_PARAMETER_COUNT])
        .expect("zero defects are valid")
}

/// Defects drawn uniformly in +-`size` mm and +-`size` deg.
fn random_defects(
    rng: &mut ChaCha8Rng,
    template: &ParallelogramGeometry,
    size: f64,
) -> ParallelogramGeometry {
    let d: Vec<f64> = (0..PARALLELOGRAM_PARAMETER_COUNT)
        .map(|k| {
            let v = size * rng.random_range(-1.0..1.0);
            match parallelogram_parameter_kind(k) {
                ParameterKind::Length => v,
                ParameterKind::Angle => v.to_radians(),
            }
        })
        .collect();
    template.with_defect_vector(&d).expect("finite defects")
}

/// The paper's 22 and every defect but `plate_bar_radial0`, which fixes the constant turn of
/// the plate about z0 that no single reflector sees.
fn paper_and_visible_defects() -> ParameterSelection {
    let mut names = ParameterSelection::paper_default().names();
    names.extend(
        PARALLELOGRAM_PARAMETER_NAMES
            .iter()
            .filter(|n| **n != "plate_bar_radial0"),
    );
    ParameterSelection::from_names(&names).unwrap()
}

/// A campaign of `count` poses on the robot `truth` (with its parallelograms): commanded
/// through the nominal IKM, well inside the workspace, the reflector measured with Gaussian
/// noise `sigma` per coordinate in a shifted and turned tracker frame.
fn campaign_with_defects(
    rng: &mut ChaCha8Rng,
    truth: &Geometry,
    count: usize,
    sigma: f64,
) -> (Vec<Joints>, Vec<[f64; 3]>) {
    let nominal = Geometry::par4_nominal().kinematics();
    let real = truth.parallelogram_kinematics();
    let limits = WorkspaceLimits {
        joint_min: -40f64.to_radians(),
        joint_max: 40f64.to_radians(),
        max_parallel_condition: 30.0,
        min_serial_margin: 0.3,
    };
    let frame = common::random_frame(rng);
    let (mut joints, mut points) = (Vec::new(), Vec::new());
    while joints.len() < count {
        let commanded = Pose::from_degrees(
            rng.random_range(-300.0..300.0),
            rng.random_range(-330.0..230.0),
            rng.random_range(-650.0..-250.0),
            rng.random_range(-40.0..40.0),
        );
        if !nominal.in_workspace(&commanded, &limits) {
            continue;
        }
        let q = nominal.ikm(&commanded).unwrap();
        let Ok(plate) = real.fkm_cold(&q) else {
            continue;
        };
        if !real.perfect().in_workspace(&plate.pose, &limits) {
            continue;
        }
        joints.push(q);
        points.push(common::measure(
            rng,
            &frame,
            real.reflector_point(&plate),
            sigma,
        ));
    }
    (joints, points)
}

/// A nominal with the fixture's perfect parallelograms.
fn nominal_with_perfect_parallelograms() -> Geometry {
    Geometry::par4_nominal()
        .with_parallelogram(Some(perfect_fixture_parallelograms()))
        .unwrap()
}

/// The options of these tests: the identification alone, without the outlier test.
fn options_for(selection: ParameterSelection) -> IdentifyOptions {
    IdentifyOptions {
        selection,
        outliers: OutlierOptions {
            handling: OutlierHandling::Keep,
            ..OutlierOptions::default()
        },
        ..IdentifyOptions::default()
    }
}

fn step_of(index: usize) -> f64 {
    match selectable_parameter_kind(index) {
        ParameterKind::Length => 1e-4,
        ParameterKind::Angle => 1e-6,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 8, ..ProptestConfig::default() })]

    /// The dense distance Jacobian over K, the tied tilts and the 24 defects, at a robot with
    /// defects and tilts, against central finite differences of the residuals; and the
    /// streamed normal equations over the same selection equal J^T J and J^T r of it.
    #[test]
    fn defect_columns_match_finite_differences(seed in any::<u64>(), size in 0.01f64..0.2, all_pairs in any::<bool>()) {
        let mut rng = common::rng(seed);
        let mut truth = common::random_truth(&mut rng, 2.0, 0.2);
        truth.chains[0].tilt = 0.1f64.to_radians();
        truth.chains[2].tilt = 0.1f64.to_radians();
        let truth = truth
            .with_parallelogram(Some(random_defects(&mut rng, &perfect_fixture_parallelograms(), size)))
            .unwrap();
        let (joints, points) = campaign_with_defects(&mut rng, &truth, 16, 0.01);
        let campaign = Campaign::new(joints, points).unwrap();
        let mut names = ParameterSelection::paper_default().names();
        names.extend(["tilt02", "defects"]);
        let selection = ParameterSelection::from_names(&names).unwrap();
        let pairs = if all_pairs { PairSelection::All } else { PairSelection::Consecutive }
            .pairs(campaign.len())
            .unwrap();
        // Linearised at the truth, whose workspace margins the poses respect.
        let start = cold_poses(&truth, &campaign).unwrap();
        let mut problem = DistanceProblem::new(&truth, &selection, &campaign, start.clone(), &pairs);
        let x0 = selection.extract(&truth);
        let (m, n) = (pairs.len(), x0.len());
        let mut r = vec![0.0; m];
        problem.residuals(&x0, &mut r).unwrap();
        let mut jacobian = Mat::<f64>::zeros(m, n);
        problem.jacobian(&x0, jacobian.as_mut()).unwrap();
        for (col, &index) in selection.indices().iter().enumerate() {
            let step = step_of(index);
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
                let tolerance = 1e-5 * analytic.abs().max(1.0) + 4e-10 / step;
                prop_assert!(
                    (fd - analytic).abs() <= tolerance,
                    "pair {k}, {}: {analytic} vs {fd}", selection.names()[col]
                );
            }
        }
        let mut streamed = StreamedDistanceProblem::new(&truth, &selection, &campaign, start, &pairs);
        let (mut jtj, mut jtr) = (Mat::<f64>::zeros(n, n), vec![0.0; n]);
        streamed.sum_of_squares(&x0).unwrap();
        streamed.normal_equations(&x0, jtj.as_mut(), &mut jtr).unwrap();
        let dense_jtj = jacobian.transpose() * &jacobian;
        let scale = (0..n).map(|i| dense_jtj[(i, i)].abs()).fold(0.0, f64::max);
        for i in 0..n {
            let g: f64 = (0..m).map(|k| jacobian[(k, i)] * r[k]).sum();
            prop_assert!((g - jtr[i]).abs() <= 1e-9 * scale.sqrt().max(1.0), "J^T r {i}: {} vs {g}", jtr[i]);
            for j in 0..n {
                prop_assert!(
                    (dense_jtj[(i, j)] - jtj[(i, j)]).abs() <= 1e-9 * scale,
                    "J^T J ({i}, {j}): {} vs {}", jtj[(i, j)], dense_jtj[(i, j)]
                );
            }
        }
    }
}

/// A perfect `[parallelogram]` section and no defect selected: the plate stays parallel and
/// the reflector offset is a constant translation. Without lever arms the identification is
/// the paper's bit for bit; with the fixture's, the residuals and the Jacobian at the nominal
/// agree to 1e-12 (the offset only changes the rounding of the points), and the optimum to
/// the solver's tolerance.
#[test]
fn perfect_parallelograms_identify_as_the_papers_model() {
    let mut rng = common::rng(5);
    let truth = common::random_truth(&mut rng, 2.0, 0.2);
    let c = common::campaign(&mut rng, truth, 60, NOISE_MM);
    let campaign = c.measured();
    let pairs = PairSelection::All.pairs(campaign.len()).unwrap();
    let selection = ParameterSelection::paper_default();
    let options = options_for(selection.clone());
    let plain = Geometry::par4_nominal();
    let paper = identify_distances(&plain, &campaign, &pairs, &options).unwrap();
    let mut bare = perfect_fixture_parallelograms();
    bare.reflector = [0.0; 3];
    let without_offset = plain.with_parallelogram(Some(bare)).unwrap();
    let same = identify_distances(&without_offset, &campaign, &pairs, &options).unwrap();
    assert_eq!(paper.geometry.to_vector(), same.geometry.to_vector());
    assert_eq!(paper.after.rms_mm.to_bits(), same.after.rms_mm.to_bits());
    assert!(same.geometry.parallelogram.is_some(), "the section is kept");

    let with_offset = nominal_with_perfect_parallelograms();
    let linearised = |nominal: &Geometry| {
        let start = cold_poses(nominal, &campaign).unwrap();
        let mut problem = DistanceProblem::new(nominal, &selection, &campaign, start, &pairs);
        let x0 = selection.extract(nominal);
        let mut r = vec![0.0; pairs.len()];
        problem.residuals(&x0, &mut r).unwrap();
        let mut j = Mat::<f64>::zeros(pairs.len(), selection.len());
        problem.jacobian(&x0, j.as_mut()).unwrap();
        (r, j)
    };
    let ((r0, j0), (r1, j1)) = (linearised(&plain), linearised(&with_offset));
    let worst_r = r0
        .iter()
        .zip(&r1)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let worst_j = (0..j0.nrows())
        .flat_map(|k| (0..j0.ncols()).map(move |c| (k, c)))
        .map(|(k, c)| (j0[(k, c)] - j1[(k, c)]).abs())
        .fold(0.0, f64::max);
    let through = identify_distances(&with_offset, &campaign, &pairs, &options).unwrap();
    let (a, b) = (paper.geometry.to_vector(), through.geometry.to_vector());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    println!(
        "perfect [parallelogram] section with the fixture's reflector offset against the paper's path: residuals {worst_r:.3e} mm, Jacobian {worst_j:.3e}, identified parameters {worst:.3e} (mm or rad)"
    );
    assert!(worst_r <= 1e-12 && worst_j <= 1e-12, "{worst_r} {worst_j}");
    assert!(worst < 1e-6, "worst difference {worst}");
}

/// The four `plate_bar_radial` together are refused before any solve, with the constant turn
/// about z0 named, by the distance and the inverse formulations alike; defects without a
/// `[parallelogram]` section, and the outlier test, are refused with their typed errors.
#[test]
fn invisible_combinations_are_named_and_refused() {
    let mut rng = common::rng(11);
    let truth = Geometry::par4_nominal()
        .with_parallelogram(Some(random_defects(
            &mut rng,
            &perfect_fixture_parallelograms(),
            0.05,
        )))
        .unwrap();
    let (joints, points) = campaign_with_defects(&mut rng, &truth, 60, NOISE_MM);
    let campaign = Campaign::new(joints, points).unwrap();
    let pairs = PairSelection::All.pairs(campaign.len()).unwrap();
    let nominal = nominal_with_perfect_parallelograms();
    let mut names = ParameterSelection::paper_default().names();
    names.push("defects");
    let all = ParameterSelection::from_names(&names).unwrap();
    assert_eq!(all.len(), 22 + 24);
    match identify_distances(&nominal, &campaign, &pairs, &options_for(all.clone())) {
        Err(IdentifyError::RankDeficient {
            rank,
            parameters,
            combinations,
        }) => {
            println!("rank {rank} of {parameters}:\n{combinations}");
            assert_eq!(parameters, 46);
            assert_eq!(rank, 45, "one combination is invisible");
            assert!(
                combinations.contains("constant turn of the plate about z0"),
                "{combinations}"
            );
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    let visible = paper_and_visible_defects();
    let at_nominal = cold_poses(&nominal, &campaign).unwrap();
    let mut problem = DistanceProblem::new(&nominal, &visible, &campaign, at_nominal, &pairs);
    let x0 = visible.extract(&nominal);
    let mut r = vec![0.0; pairs.len()];
    problem.residuals(&x0, &mut r).unwrap();
    let mut j = Mat::<f64>::zeros(pairs.len(), visible.len());
    problem.jacobian(&x0, j.as_mut()).unwrap();
    let analysis = analyse_identifiability(j.as_ref(), &visible.columns(), &nominal, 1e-10);
    println!(
        "22 + 23 defects, fixture lever arms: rank {} of {}, condition {:.3e}, smallest singular values {:?}",
        analysis.rank,
        visible.len(),
        analysis.condition_number,
        &analysis.singular_values[analysis.singular_values.len() - 3..]
    );
    assert!(analysis.is_full_rank(), "{:?}", analysis.null_space);
    assert!(matches!(
        identify_distances(&Geometry::par4_nominal(), &campaign, &pairs, &options_for(visible.clone())),
        Err(IdentifyError::DefectsWithoutParallelogram { name }) if name == "rod_difference0"
    ));
    // The inverse formulation sees the same: every defect refused with the constant turn
    // named, the visible ones accepted.
    let inverse = |selection: &ParameterSelection| IdentifyOptions {
        formulation: par4_identify::Formulation::Ikm,
        ..options_for(selection.clone())
    };
    match identify(&nominal, &campaign, &pairs, &inverse(&all)) {
        Err(IdentifyError::RankDeficient {
            rank,
            parameters,
            combinations,
        }) => {
            println!("inverse formulation: rank {rank} of {parameters}:\n{combinations}");
            assert_eq!(parameters, 46 + 6, "the frame's 6 with the selection");
            assert_eq!(rank, 45 + 6, "one combination is invisible");
            assert!(
                combinations.contains("constant turn of the plate about z0"),
                "{combinations}"
            );
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    let accepted = identify(&nominal, &campaign, &pairs, &inverse(&visible)).unwrap();
    assert!(accepted.identification.report.termination.converged());
}

/// The lever arms (plate joints, reflector) multiply omega, which is zero at perfect
/// parallelograms: at such a nominal no residual and no column of K depends on them, so the
/// data cannot identify them and they come from the drawing; but the defects' columns do, so
/// what the analysis says of the defects depends on them (condition numbers printed).
#[test]
fn lever_arms_are_invisible_and_set_what_the_defects_show() {
    let mut rng = common::rng(12);
    let with_arms = nominal_with_perfect_parallelograms();
    let mut bare = perfect_fixture_parallelograms();
    bare.reflector = [0.0; 3];
    for c in &mut bare.chains {
        c.plate_joint = [0.0; 3];
    }
    let without_arms = Geometry::par4_nominal()
        .with_parallelogram(Some(bare))
        .unwrap();
    let truth = common::random_truth(&mut rng, 2.0, 0.2)
        .with_parallelogram(Some(random_defects(
            &mut rng,
            &perfect_fixture_parallelograms(),
            0.05,
        )))
        .unwrap();
    let (joints, points) = campaign_with_defects(&mut rng, &truth, 60, NOISE_MM);
    let campaign = Campaign::new(joints, points).unwrap();
    let pairs = PairSelection::All.pairs(campaign.len()).unwrap();
    let visible = paper_and_visible_defects();
    let linearised = |nominal: &Geometry| {
        let start = cold_poses(nominal, &campaign).unwrap();
        let mut problem = DistanceProblem::new(nominal, &visible, &campaign, start, &pairs);
        let x0 = visible.extract(nominal);
        let mut r = vec![0.0; pairs.len()];
        problem.residuals(&x0, &mut r).unwrap();
        let mut j = Mat::<f64>::zeros(pairs.len(), visible.len());
        problem.jacobian(&x0, j.as_mut()).unwrap();
        let analysis = analyse_identifiability(j.as_ref(), &visible.columns(), nominal, 1e-10);
        (r, j, analysis)
    };
    let (r0, j0, a0) = linearised(&with_arms);
    let (r1, j1, a1) = linearised(&without_arms);
    let worst_r = r0
        .iter()
        .zip(&r1)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let column_difference = |c: usize| {
        (0..j0.nrows())
            .map(|k| (j0[(k, c)] - j1[(k, c)]).abs())
            .fold(0.0, f64::max)
    };
    let worst_k = (0..22).map(column_difference).fold(0.0, f64::max);
    let least_defect = (22..visible.len())
        .map(column_difference)
        .fold(f64::INFINITY, f64::min);
    println!(
        "lever arms of the fixture against none: residuals differ by {worst_r:.3e} mm, K's columns by {worst_k:.3e}, every defect column by at least {least_defect:.3e}; condition {:.3e} (rank {}) with them, {:.3e} (rank {}) without",
        a0.condition_number, a0.rank, a1.condition_number, a1.rank
    );
    assert!(worst_r <= 1e-9 && worst_k <= 1e-9, "{worst_r} {worst_k}");
    assert!(least_defect > 1e-6, "{least_defect}");
}

/// The invisible direction of the paper's 22 and the 24 defects at `nominal` on `campaign`
/// (the constant turn about z0 with the motor positions that absorb it), in internal units
/// over the columns of `all`, scaled to one unit of `plate_bar_radial0`.
fn constant_turn_direction(
    nominal: &Geometry,
    campaign: &Campaign,
    all: &ParameterSelection,
) -> Vec<f64> {
    let pairs = PairSelection::All.pairs(campaign.len()).unwrap();
    let start = cold_poses(nominal, campaign).unwrap();
    let mut problem = DistanceProblem::new(nominal, all, campaign, start, &pairs);
    let x0 = all.extract(nominal);
    let mut r = vec![0.0; pairs.len()];
    problem.residuals(&x0, &mut r).unwrap();
    let mut j = Mat::<f64>::zeros(pairs.len(), all.len());
    problem.jacobian(&x0, j.as_mut()).unwrap();
    let analysis = analyse_identifiability(j.as_ref(), &all.columns(), nominal, 1e-10);
    assert_eq!(analysis.null_space.len(), 1, "{:?}", analysis.null_space);
    let names = all.names();
    let kinds = all.kinds();
    let mut d = vec![0.0; all.len()];
    for (name, coefficient) in &analysis.null_space[0].terms {
        let c = names.iter().position(|n| n == name).unwrap();
        d[c] = match kinds[c] {
            ParameterKind::Length => *coefficient,
            ParameterKind::Angle => coefficient.to_radians(),
        };
    }
    let lead = names
        .iter()
        .position(|n| *n == "plate_bar_radial0")
        .unwrap();
    let scale = d[lead];
    d.iter().map(|v| v / scale).collect()
}

/// The true values of `selection`'s columns in the gauge that `plate_bar_radial0` fixes: the
/// truth moved along the invisible direction until its `plate_bar_radial0` is the nominal's
/// (zero), which is what the identification can recover.
fn truth_in_gauge(
    truth: &Geometry,
    all: &ParameterSelection,
    direction: &[f64],
    selection: &ParameterSelection,
) -> Vec<f64> {
    let t = all.extract(truth);
    let names = all.names();
    let lead = names
        .iter()
        .position(|n| *n == "plate_bar_radial0")
        .unwrap();
    let shift = t[lead];
    selection
        .names()
        .iter()
        .map(|name| {
            let c = names.iter().position(|n| n == name).unwrap();
            t[c] - shift * direction[c]
        })
        .collect()
}

/// Robots with random errors of the paper's 22 parameters and random defects (+-0.05 mm and
/// deg), 120 poses, all pairs, identified from the nominal with its perfect parallelograms with
/// the paper's 22 and the 23 visible defects: the residuals back at the noise, and over the
/// campaigns every estimate's error (against the truth in the gauge `plate_bar_radial0 = 0`)
/// divided by its reported standard deviation spreads like a standard normal (rms about 1,
/// none beyond 4.5), the paper's 22 as the defects. The same K on robots with perfect
/// parallelograms, identified with the paper's 22, give the reference errors of K.
#[test]
fn defects_are_identified_within_their_standard_deviations() {
    let campaigns = 30;
    let mut rng = common::rng(2026);
    let selection = paper_and_visible_defects();
    let mut names = ParameterSelection::paper_default().names();
    names.push("defects");
    let all = ParameterSelection::from_names(&names).unwrap();
    let nominal = nominal_with_perfect_parallelograms();
    let template = perfect_fixture_parallelograms();
    let mut direction = None;
    let (mut paper_sq, mut defect_sq, mut worst_ratio) = (0.0, 0.0, 0.0f64);
    let mut rms_after = Vec::new();
    let (mut k_errors_with, mut k_errors_perfect) = (Vec::new(), Vec::new());
    let (mut k_errors_ignored, mut rms_ignored) = (Vec::new(), Vec::new());
    let mut ratio_per_column = vec![0.0; selection.len()];
    for run in 0..campaigns {
        let k_truth = common::random_truth(&mut rng, 2.0, 0.2);
        let truth = k_truth
            .with_parallelogram(Some(random_defects(&mut rng, &template, 0.05)))
            .unwrap();
        let (joints, points) = campaign_with_defects(&mut rng, &truth, 120, NOISE_MM);
        let campaign = Campaign::new(joints, points).unwrap();
        let pairs = PairSelection::All.pairs(campaign.len()).unwrap();
        let direction = direction
            .get_or_insert_with(|| constant_turn_direction(&nominal, &campaign, &all))
            .clone();
        let options = options_for(selection.clone());
        let found = identify_distances(&nominal, &campaign, &pairs, &options)
            .unwrap_or_else(|e| panic!("run {run}: {e}"));
        assert!(
            found.report.termination.converged(),
            "run {run}: {:?}",
            found.report.termination
        );
        rms_after.push(found.after.rms_mm);
        let x = selection.extract(&found.geometry);
        let t = truth_in_gauge(&truth, &all, &direction, &selection);
        let std = &found.uncertainty.std;
        for c in 0..selection.len() {
            let ratio = (x[c] - t[c]) / std[c];
            if c < 22 {
                paper_sq += ratio * ratio;
            } else {
                defect_sq += ratio * ratio;
            }
            worst_ratio = worst_ratio.max(ratio.abs());
            ratio_per_column[c] += ratio * ratio / campaigns as f64;
        }
        let worst_length = |x: &[f64], t: &[f64]| {
            (0..22)
                .filter(|&c| selection.kinds()[c] == ParameterKind::Length)
                .map(|c| (x[c] - t[c]).abs())
                .fold(0.0, f64::max)
        };
        k_errors_with.push(worst_length(&x, &t));
        // The same campaign identified with the paper's 22 alone, the defects ignored.
        let paper = ParameterSelection::paper_default();
        let ignored = identify_distances(
            &Geometry::par4_nominal(),
            &campaign,
            &pairs,
            &options_for(paper.clone()),
        )
        .unwrap_or_else(|e| panic!("run {run}, defects ignored: {e}"));
        k_errors_ignored.push(worst_length(
            &paper.extract(&ignored.geometry),
            &paper.extract(&k_truth),
        ));
        rms_ignored.push(ignored.after.rms_mm);
        // The same K with perfect parallelograms, the paper's 22 on the paper's path.
        let (joints, points) = campaign_with_defects(&mut rng, &k_truth, 120, NOISE_MM);
        let campaign = Campaign::new(joints, points).unwrap();
        let reference = identify_distances(
            &Geometry::par4_nominal(),
            &campaign,
            &pairs,
            &options_for(paper.clone()),
        )
        .unwrap_or_else(|e| panic!("run {run}, perfect robot: {e}"));
        k_errors_perfect.push(worst_length(
            &paper.extract(&reference.geometry),
            &paper.extract(&k_truth),
        ));
    }
    let paper_rms = (paper_sq / (22 * campaigns) as f64).sqrt();
    let defect_rms = (defect_sq / ((selection.len() - 22) * campaigns) as f64).sqrt();
    let max_rms = rms_after.iter().copied().fold(0.0, f64::max);
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "{campaigns} campaigns, 120 poses, all pairs: distance rms after, max {max_rms:.4} mm; error/std rms: paper's 22 {paper_rms:.3}, defects {defect_rms:.3}, worst |error/std| {worst_ratio:.2}; worst length error of K, median: {:.4} mm with the defects identified, {:.4} mm on the same K with perfect parallelograms",
        median(&mut k_errors_with),
        median(&mut k_errors_perfect)
    );
    println!(
        "the same campaigns with the paper's 22 alone: distance rms after, median {:.4} mm; worst length error of K, median {:.4} mm",
        median(&mut rms_ignored),
        median(&mut k_errors_ignored)
    );
    for c in 22..selection.len() {
        println!(
            "  {:>22}: rms error/std {:.2}",
            selection.names()[c],
            ratio_per_column[c].sqrt()
        );
    }
    assert!(max_rms < 0.02, "residuals at the noise: {max_rms}");
    assert!(
        (0.8..1.25).contains(&paper_rms),
        "paper's 22: error/std rms {paper_rms}"
    );
    assert!(
        (0.8..1.25).contains(&defect_rms),
        "defects: error/std rms {defect_rms}"
    );
    assert!(worst_ratio < 4.5, "worst error/std {worst_ratio}");
}

/// The position formulation identifies the same defects from the registered points.
#[test]
fn positions_identify_the_defects() {
    let mut rng = common::rng(77);
    // The truth in the gauge the selection fixes (plate_bar_radial0 = 0), so that the data
    // without noise can be fitted exactly: the constant turn is invisible to first order only.
    let mut defects = random_defects(&mut rng, &perfect_fixture_parallelograms(), 0.05);
    defects.chains[0].plate_bar_radial = 0.0;
    let truth = common::random_truth(&mut rng, 2.0, 0.2)
        .with_parallelogram(Some(defects))
        .unwrap();
    let (joints, points) = campaign_with_defects(&mut rng, &truth, 120, 0.0);
    let campaign = Campaign::new(joints, points).unwrap();
    let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
    let selection = paper_and_visible_defects();
    let nominal = nominal_with_perfect_parallelograms();
    let found =
        identify_positions(&nominal, &campaign, &pairs, &options_for(selection.clone())).unwrap();
    let x = selection.extract(&found.identification.geometry);
    let t = selection.extract(&truth);
    let worst = (0..selection.len())
        .map(|c| (x[c] - t[c]).abs())
        .fold(0.0, f64::max);
    println!(
        "positions, no noise: worst error {worst:.3e} (mm or rad), rms after {:.3e} mm",
        found.identification.after.rms_mm
    );
    assert!(found.identification.after.rms_mm < 1e-6);
    assert!(worst < 1e-5, "worst {worst}");
}

/// The outlier test judges each shot's reflector (which turns with the plate) when the geometry
/// has parallelograms: on a robot with defects identified with the visible defects (all pairs),
/// and on a robot with perfect parallelograms identified with the paper's 22 (consecutive
/// pairs), shots moved by 1.5 to 2.5 mm are found and left out by the default test, no other
/// shot is, and the result is that of the campaign without them.
#[test]
fn bad_shots_are_left_out_on_a_robot_with_defects() {
    let mut rng = common::rng(29);
    let with_defects = Geometry::par4_nominal()
        .with_parallelogram(Some(random_defects(
            &mut rng,
            &perfect_fixture_parallelograms(),
            0.05,
        )))
        .unwrap();
    let nominal = nominal_with_perfect_parallelograms();
    for (truth, selection, pairs) in [
        (
            &with_defects,
            paper_and_visible_defects(),
            PairSelection::All,
        ),
        (
            &nominal,
            ParameterSelection::paper_default(),
            PairSelection::Consecutive,
        ),
    ] {
        let (joints, clean) = campaign_with_defects(&mut rng, truth, 120, NOISE_MM);
        let bad = [9, 40, 77, 111];
        let mut points = clean.clone();
        for &row in &bad {
            let size = rng.random_range(1.5..2.5);
            let direction: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let norm = direction.iter().map(|d| d * d).sum::<f64>().sqrt();
            for c in 0..3 {
                points[row][c] += size * direction[c] / norm;
            }
        }
        let pairs = pairs.pairs(joints.len()).unwrap();
        let spoiled = Campaign::new(joints.clone(), points).unwrap();
        let options = IdentifyOptions {
            selection: selection.clone(),
            ..IdentifyOptions::default()
        };
        let found = identify(&nominal, &spoiled, &pairs, &options)
            .unwrap()
            .identification;
        let mut left_out: Vec<usize> = found.outliers.iter().map(|o| o.index).collect();
        left_out.sort_unstable();
        assert_eq!(left_out, bad, "{} parameters", selection.len());
        // The same campaign without the bad shots, identified without the test.
        let kept: Vec<usize> = (0..joints.len()).filter(|k| !bad.contains(k)).collect();
        let without = Campaign::new(
            kept.iter().map(|&k| joints[k]).collect(),
            kept.iter().map(|&k| clean[k]).collect(),
        )
        .unwrap();
        let kept_pairs: Vec<(usize, usize)> = pairs
            .iter()
            .filter_map(|&(a, b)| {
                Some((
                    kept.iter().position(|&k| k == a)?,
                    kept.iter().position(|&k| k == b)?,
                ))
            })
            .collect();
        let reference = identify(
            &nominal,
            &without,
            &kept_pairs,
            &options_for(selection.clone()),
        )
        .unwrap()
        .identification;
        let (x, y) = (
            selection.extract(&found.geometry),
            selection.extract(&reference.geometry),
        );
        for (i, (a, b)) in x.iter().zip(&y).enumerate() {
            let std = reference.uncertainty.std[i];
            assert!(
                (a - b).abs() <= 0.3 * std + 1e-9,
                "{}: {a} against {b} without the bad shots (std {std})",
                selection.names()[i]
            );
        }
        assert!(
            found.after.rms_mm < 1.5 * NOISE_MM * 2f64.sqrt(),
            "rms {} mm",
            found.after.rms_mm
        );
    }
}

/// Robots with random errors of the paper's 22 parameters and random defects (+-0.05 mm and
/// deg), 120 poses, identified from the nominal with its perfect parallelograms with the
/// paper's 22 and the 23 visible defects by the inverse formulation (`formulation = "ikm"`):
/// the IKM residuals back at the level of the same K on robots with perfect parallelograms
/// identified with the paper's 22 (the noise), and over the campaigns every estimate's error
/// (against the truth in the gauge `plate_bar_radial0 = 0`) divided by its reported standard
/// deviation spreads like a standard normal (rms about 1, none beyond 4.5).
#[test]
fn ikm_identifies_the_defects_within_their_standard_deviations() {
    let campaigns = 30;
    let mut rng = common::rng(4049);
    let selection = paper_and_visible_defects();
    let mut names = ParameterSelection::paper_default().names();
    names.push("defects");
    let all = ParameterSelection::from_names(&names).unwrap();
    let nominal = nominal_with_perfect_parallelograms();
    let template = perfect_fixture_parallelograms();
    let ikm = |selection: &ParameterSelection| IdentifyOptions {
        formulation: par4_identify::Formulation::Ikm,
        ..options_for(selection.clone())
    };
    let mut direction = None;
    let (mut paper_sq, mut defect_sq, mut worst_ratio) = (0.0, 0.0, 0.0f64);
    let (mut rms_with, mut rms_reference, mut rms_ignored) = (Vec::new(), Vec::new(), Vec::new());
    let mut distance_rms = Vec::new();
    for run in 0..campaigns {
        let k_truth = common::random_truth(&mut rng, 2.0, 0.2);
        let truth = k_truth
            .with_parallelogram(Some(random_defects(&mut rng, &template, 0.05)))
            .unwrap();
        let (joints, points) = campaign_with_defects(&mut rng, &truth, 120, NOISE_MM);
        let campaign = Campaign::new(joints, points).unwrap();
        let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
        let direction = direction
            .get_or_insert_with(|| constant_turn_direction(&nominal, &campaign, &all))
            .clone();
        let found = identify(&nominal, &campaign, &pairs, &ikm(&selection))
            .unwrap_or_else(|e| panic!("run {run}: {e}"));
        let inverse = found
            .inverse
            .as_ref()
            .expect("the inverse formulation's result");
        assert!(
            inverse.report.termination.converged(),
            "run {run}: {:?}",
            inverse.report.termination
        );
        assert!(
            inverse.excluded.is_empty(),
            "run {run}: {:?}",
            inverse.excluded
        );
        rms_with.push(inverse.after.rms_mm);
        distance_rms.push(found.identification.after.rms_mm);
        let x = selection.extract(&inverse.geometry);
        let t = truth_in_gauge(&truth, &all, &direction, &selection);
        let std = &inverse.uncertainty.std;
        for c in 0..selection.len() {
            let ratio = (x[c] - t[c]) / std[c];
            if c < 22 {
                paper_sq += ratio * ratio;
            } else {
                defect_sq += ratio * ratio;
            }
            worst_ratio = worst_ratio.max(ratio.abs());
        }
        // The same campaign with the paper's 22 alone, the defects ignored.
        let paper = ParameterSelection::paper_default();
        let ignored = identify(&Geometry::par4_nominal(), &campaign, &pairs, &ikm(&paper))
            .unwrap_or_else(|e| panic!("run {run}, defects ignored: {e}"));
        rms_ignored.push(ignored.inverse.as_ref().unwrap().after.rms_mm);
        // The same K with perfect parallelograms, the paper's 22 on the paper's path.
        let (joints, points) = campaign_with_defects(&mut rng, &k_truth, 120, NOISE_MM);
        let campaign = Campaign::new(joints, points).unwrap();
        let reference = identify(&Geometry::par4_nominal(), &campaign, &pairs, &ikm(&paper))
            .unwrap_or_else(|e| panic!("run {run}, perfect robot: {e}"));
        rms_reference.push(reference.inverse.as_ref().unwrap().after.rms_mm);
    }
    let paper_rms = (paper_sq / (22 * campaigns) as f64).sqrt();
    let defect_rms = (defect_sq / ((selection.len() - 22) * campaigns) as f64).sqrt();
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    println!(
        "{campaigns} campaigns, 120 poses, formulation ikm: IKM residual rms after, median / max: {:.4} / {:.4} mm with the defects identified, {:.4} / {:.4} mm on the same K with perfect parallelograms, {:.4} / {:.4} mm with the defects ignored; consecutive distance rms after, max {:.4} mm; error/std rms: paper's 22 {paper_rms:.3}, defects {defect_rms:.3}, worst |error/std| {worst_ratio:.2}",
        median(&rms_with),
        max(&rms_with),
        median(&rms_reference),
        max(&rms_reference),
        median(&rms_ignored),
        max(&rms_ignored),
        max(&distance_rms),
    );
    let level = median(&rms_with) / median(&rms_reference);
    assert!(
        (0.85..1.15).contains(&level),
        "IKM residuals at the noise: ratio {level}"
    );
    assert!(max(&rms_with) < 1.5 * max(&rms_reference), "{rms_with:?}");
    assert!(
        max(&distance_rms) < 0.03,
        "distances at the noise: {distance_rms:?}"
    );
    assert!(
        (0.8..1.25).contains(&paper_rms),
        "paper's 22: error/std rms {paper_rms}"
    );
    assert!(
        (0.8..1.25).contains(&defect_rms),
        "defects: error/std rms {defect_rms}"
    );
    assert!(worst_ratio < 4.5, "worst error/std {worst_ratio}");
}

/// The two-stage default (the inverse stage, then the distance solve from its estimate) with
/// the defects selected reaches the optimum of the distance formulation started at the truth;
/// the inverse formulation already puts the defects within a few of its standard deviations of
/// the truth, where the nominal's zero is many of them away.
#[test]
fn two_stage_default_reaches_the_distance_optimum_with_the_defects() {
    let mut rng = common::rng(613);
    // Defects large enough (+-0.2 mm and deg) that the nominal's zero is far from them.
    let mut defects = random_defects(&mut rng, &perfect_fixture_parallelograms(), 0.2);
    defects.chains[0].plate_bar_radial = 0.0;
    let truth = common::random_truth(&mut rng, 2.0, 0.2)
        .with_parallelogram(Some(defects))
        .unwrap();
    let (joints, points) = campaign_with_defects(&mut rng, &truth, 120, NOISE_MM);
    let campaign = Campaign::new(joints, points).unwrap();
    let selection = paper_and_visible_defects();
    let nominal = nominal_with_perfect_parallelograms();
    // The truth's selected values with the nominal's fixed ones: the same model as the
    // nominal's, started elsewhere.
    let at_truth = selection
        .geometry_of(&nominal, &selection.extract(&truth))
        .unwrap();
    for pairs in [PairSelection::Consecutive, PairSelection::All] {
        let pairs = pairs.pairs(campaign.len()).unwrap();
        let two_stage =
            identify_distances(&nominal, &campaign, &pairs, &options_for(selection.clone()))
                .unwrap();
        let stage = two_stage.inverse_stage.as_ref().expect("an inverse stage");
        assert!(stage.termination.converged(), "{:?}", stage.termination);
        assert!(stage.not_used.is_none(), "{:?}", stage.not_used);
        let from_truth = identify_distances(
            &at_truth,
            &campaign,
            &pairs,
            &IdentifyOptions {
                start: par4_identify::Start::Nominal,
                ..options_for(selection.clone())
            },
        )
        .unwrap();
        assert!(two_stage.report.termination.converged());
        assert!(from_truth.report.termination.converged());
        let (a, b) = (
            selection.extract(&two_stage.geometry),
            selection.extract(&from_truth.geometry),
        );
        let std = &from_truth.uncertainty.std;
        let worst = (0..selection.len())
            .map(|c| (a[c] - b[c]).abs() / std[c])
            .fold(0.0, f64::max);
        // The inverse formulation's own estimate of the defects, against the truth.
        let inverse =
            par4_identify::identify_inverse(&nominal, &campaign, &options_for(selection.clone()))
                .unwrap();
        let (s, t) = (
            selection.extract(&inverse.geometry),
            selection.extract(&truth),
        );
        let inverse_std = &inverse.uncertainty.std;
        let stage_defects = (22..selection.len())
            .map(|c| (s[c] - t[c]).abs() / inverse_std[c])
            .fold(0.0, f64::max);
        let nominal_defects = (22..selection.len())
            .map(|c| t[c].abs() / inverse_std[c])
            .fold(0.0, f64::max);
        println!(
            "{} pairs: two-stage against the distance optimum from the truth, worst |difference|/std {worst:.2e}, rms after {:.6} / {:.6} mm; the inverse formulation's defects from the truth, worst {stage_defects:.2} of its std (the nominal's zero: {nominal_defects:.2})",
            pairs.len(),
            two_stage.after.rms_mm,
            from_truth.after.rms_mm
        );
        assert!(worst < 1e-3, "worst difference {worst} std");
        assert!(
            (two_stage.after.rms_mm - from_truth.after.rms_mm).abs() <= 1e-9,
            "{} {}",
            two_stage.after.rms_mm,
            from_truth.after.rms_mm
        );
        assert!(stage_defects < 4.5, "{stage_defects}");
        assert!(nominal_defects > 3.0 * stage_defects, "{nominal_defects}");
    }
}
