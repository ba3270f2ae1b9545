//! Robust losses: the derivatives of each rho and the corrected residual blocks against finite
//! differences, the robust cost the solver minimises and reports (scalar and 3-vector blocks),
//! every formulation and backend honouring the loss, masking and swamping with
//! `outliers = "exclude"` for each loss, and honest standard deviations after a robust fit.

use crate::common;

use faer::MatMut;
use par4_identify::{
    DistanceSolver, EvaluationFailed, Formulation, Identification, IdentifyOptions,
    LeastSquaresProblem, LmOptions, Loss, OutlierAction, OutlierHandling, OutlierOptions,
    PairSelection, identify, levenberg_marquardt,
};
use par4_model::{Geometry, ParameterKind, parameter_kind};
use proptest::prelude::*;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The paper's tracker noise: 0.015 / sqrt(3) mm per coordinate.
const SIGMA: f64 = 0.015 / 1.732_050_807_568_877_2;

fn loss_of(kind: u8, scale: f64) -> Loss {
    match kind % 3 {
        0 => Loss::Huber { scale },
        1 => Loss::SoftL1 { scale },
        _ => Loss::Cauchy { scale },
    }
}

fn robust_losses() -> [Loss; 3] {
    let scale = par4_identify::DEFAULT_LOSS_SCALE_MM;
    [
        Loss::Huber { scale },
        Loss::SoftL1 { scale },
        Loss::Cauchy { scale },
    ]
}

/// A smooth block of `size` residuals of x in R^3: r_i = a_i . x + b_i + (x . x) c_i / 2, with
/// its Jacobian rows a_i + c_i x.
struct Block {
    a: Vec<[f64; 3]>,
    b: Vec<f64>,
    c: Vec<f64>,
}

impl Block {
    fn residuals(&self, x: &[f64; 3]) -> Vec<f64> {
        let xx = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
        (0..self.b.len())
            .map(|i| {
                let a = self.a[i];
                a[0] * x[0] + a[1] * x[1] + a[2] * x[2] + self.b[i] + 0.5 * xx * self.c[i]
            })
            .collect()
    }

    fn jacobian(&self, x: &[f64; 3]) -> Vec<[f64; 3]> {
        (0..self.b.len())
            .map(|i| std::array::from_fn(|j| self.a[i][j] + self.c[i] * x[j]))
            .collect()
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// rho', rho'' against central differences of rho, over s from far below to far above a^2.
    #[test]
    fn loss_derivatives_match_finite_differences(kind in 0u8..3, scale in 0.01f64..2.0, t in 0.05f64..20.0) {
        let loss = loss_of(kind, scale);
        let s = t * t * scale * scale;
        // Huber's rho'' jumps at s = a^2: keep the differences off the kink.
        prop_assume!(!matches!(loss, Loss::Huber { .. }) || (t - 1.0).abs() > 0.01);
        let h = 1e-4 * s;
        let v = loss.evaluate(s);
        let (lo, hi) = (loss.evaluate(s - h), loss.evaluate(s + h));
        let first = (hi.rho - lo.rho) / (2.0 * h);
        let second = (hi.first - lo.first) / (2.0 * h);
        prop_assert!((first - v.first).abs() <= 1e-6 * v.first.abs().max(1e-12), "{loss:?} s {s}: rho' {} against {first}", v.first);
        prop_assert!((second - v.second).abs() <= 1e-5 * (v.first / s), "{loss:?} s {s}: rho'' {} against {second}", v.second);
        // The Ceres definitions themselves.
        let a2 = scale * scale;
        let expected = match loss {
            Loss::Huber { .. } => if s <= a2 { s } else { 2.0 * scale * s.sqrt() - a2 },
            Loss::SoftL1 { .. } => 2.0 * a2 * ((1.0 + s / a2).sqrt() - 1.0),
            Loss::Cauchy { .. } => a2 * (1.0 + s / a2).ln(),
            Loss::Squared => s,
        };
        prop_assert!((v.rho - expected).abs() <= 1e-12 * expected.abs().max(a2));
    }

    /// The corrected block (r~, J~) of a smooth residual block of 1 to 4 residuals: J~^T r~ is
    /// sqrt(rho) times the finite-difference gradient of sqrt(rho(|r(x)|^2)) (half the gradient
    /// of the robust cost), and J~^T J~ is its Gauss-Newton curvature rho' J^T J (these losses
    /// have rho'' <= 0, where Triggs' alpha is 0).
    #[test]
    fn corrected_block_matches_finite_differences_of_sqrt_rho(
        kind in 0u8..3,
        scale in 0.01f64..2.0,
        size in 1usize..=4,
        seed in any::<u64>(),
        magnitude in 0.1f64..30.0,
    ) {
        let loss = loss_of(kind, scale);
        let mut rng = common::rng(seed);
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let block = Block {
            a: (0..size).map(|_| [normal(), normal(), normal()]).collect(),
            b: (0..size).map(|_| magnitude * scale * normal()).collect(),
            c: (0..size).map(|_| 0.3 * normal()).collect(),
        };
        let x = [0.1 * normal(), 0.1 * normal(), 0.1 * normal()];
        let r = block.residuals(&x);
        let s: f64 = r.iter().map(|v| v * v).sum();
        prop_assume!(!matches!(loss, Loss::Huber { .. }) || (s.sqrt() / scale - 1.0).abs() > 0.01);
        let jacobian = block.jacobian(&x);
        let corrector = loss.corrector(&r);
        let mut corrected = r.clone();
        corrector.correct_residuals(&mut corrected);
        let mut corrected_jacobian = jacobian.clone();
        for j in 0..3 {
            let mut column: Vec<f64> = jacobian.iter().map(|row| row[j]).collect();
            corrector.correct_column(&r, &mut column, 1);
            for (row, v) in corrected_jacobian.iter_mut().zip(column) {
                row[j] = v;
            }
        }
        let sqrt_rho = |x: &[f64; 3]| {
            let r = block.residuals(x);
            loss.block_cost(&r).sqrt()
        };
        let root = sqrt_rho(&x);
        let first = loss.evaluate(s).first;
        for j in 0..3 {
            let h = 1e-6;
            let (mut up, mut down) = (x, x);
            up[j] += h;
            down[j] -= h;
            let fd = root * (sqrt_rho(&up) - sqrt_rho(&down)) / (2.0 * h);
            let analytic: f64 = corrected_jacobian.iter().zip(&corrected).map(|(row, v)| row[j] * v).sum();
            let size_of_terms: f64 = jacobian.iter().zip(&r).map(|(row, v)| (row[j] * v).abs()).sum::<f64>() * first;
            // Truncation is relative to the terms; rounding of sqrt(rho) in the quotient is
            // about 2 eps rho / h = 4.4e-10 rho, allowed with a margin of 20.
            let rounding = 1e-8 * root * root;
            prop_assert!((fd - analytic).abs() <= 1e-6 * size_of_terms + rounding,
                "{loss:?} size {size} column {j}: J~^T r~ {analytic} against {fd}");
            for k in 0..3 {
                let gn: f64 = corrected_jacobian.iter().map(|row| row[j] * row[k]).sum();
                let expected: f64 = first * jacobian.iter().map(|row| row[j] * row[k]).sum::<f64>();
                let size: f64 = first * jacobian.iter().map(|row| (row[j] * row[k]).abs()).sum::<f64>();
                prop_assert!((gn - expected).abs() <= 1e-12 * size.max(1e-300));
            }
        }
        // For one residual, |r~|^2 = rho' s and the normal-equation factors of a streamed
        // problem are the same weights.
        if size == 1 {
            let (c_h, c_g) = corrector.scalar_factors(r[0]);
            prop_assert!((c_h - first).abs() <= 1e-12 * first && (c_g - first).abs() <= 1e-12 * first);
            prop_assert!((corrected[0] * corrected[0] - first * s).abs() <= 1e-12 * first * s);
        }
    }
}

/// Locations: r_b = x - y_b, in blocks of `size` coordinates, n = `size` unknowns.
struct Location {
    size: usize,
    targets: Vec<f64>,
}

impl LeastSquaresProblem for Location {
    fn residual_count(&self) -> usize {
        self.targets.len()
    }
    fn parameter_count(&self) -> usize {
        self.size
    }
    fn residuals(&mut self, x: &[f64], residuals: &mut [f64]) -> Result<(), EvaluationFailed> {
        for (i, (r, y)) in residuals.iter_mut().zip(&self.targets).enumerate() {
            *r = x[i % self.size] - y;
        }
        Ok(())
    }
    fn jacobian(
        &mut self,
        _x: &[f64],
        mut jacobian: MatMut<'_, f64>,
    ) -> Result<(), EvaluationFailed> {
        for i in 0..self.targets.len() {
            jacobian[(i, i % self.size)] = 1.0;
        }
        Ok(())
    }
    fn residual_block_size(&self) -> usize {
        self.size
    }
}

/// 30 targets near 0 with noise 0.01 and 4 of them 2 to 5 units away, per coordinate.
fn location_targets(rng: &mut ChaCha8Rng, size: usize) -> Vec<f64> {
    let mut targets = Vec::new();
    for b in 0..30 {
        for _ in 0..size {
            let noise: f64 = StandardNormal.sample(rng);
            let gross = if b % 8 == 3 {
                rng.random_range(2.0..5.0)
            } else {
                0.0
            };
            targets.push(0.01 * noise + gross);
        }
    }
    targets
}

/// The solver minimises and reports sum rho(|r_b|^2): for scalar blocks and for blocks of
/// three coordinates taken as a whole, the reported final cost is that sum at the returned
/// point, the cost history never rises, the point is stationary (sum rho' r_b = 0), and for
/// one unknown it is the minimiser found by a fine scan of the robust cost.
#[test]
fn the_solver_minimises_and_reports_the_robust_cost() {
    for size in [1, 3] {
        for loss in [
            Loss::Huber { scale: 0.05 },
            Loss::SoftL1 { scale: 0.05 },
            Loss::Cauchy { scale: 0.05 },
        ] {
            let mut rng = common::rng(31 + size as u64);
            let targets = location_targets(&mut rng, size);
            let mut problem = Location {
                size,
                targets: targets.clone(),
            };
            let options = LmOptions {
                loss,
                ..LmOptions::default()
            };
            let result = levenberg_marquardt(&mut problem, &vec![1.0; size], &options);
            let report = &result.report;
            assert!(report.termination.converged(), "{loss:?}: {report:?}");
            let cost: f64 = result
                .residuals
                .chunks_exact(size)
                .map(|b| loss.block_cost(b))
                .sum();
            assert!(
                (report.final_sum_of_squares - cost).abs() <= 1e-12 * cost,
                "{loss:?} size {size}: reported {} against {cost}",
                report.final_sum_of_squares
            );
            for pair in report.cost_history.windows(2) {
                assert!(pair[1] <= pair[0], "{loss:?}: the cost rose");
            }
            let mut gradient = vec![0.0; size];
            for block in result.residuals.chunks_exact(size) {
                let s: f64 = block.iter().map(|v| v * v).sum();
                let w = loss.evaluate(s).first;
                for (g, r) in gradient.iter_mut().zip(block) {
                    *g += w * r;
                }
            }
            // The ftol test is relative to a cost the gross targets dominate: the gradient
            // left is that of an x within about 1e-7 of the stationary point (the curvature is
            // about 26).
            for g in &gradient {
                assert!(
                    g.abs() < 1e-6,
                    "{loss:?} size {size}: gradient {gradient:?}"
                );
            }
            // The gross targets are ignored: the estimate is near 0, not near their pull.
            let mean: f64 = targets.iter().sum::<f64>() / targets.len() as f64;
            for &x in &result.x {
                assert!(x.abs() < 0.02 && mean > 0.3, "{loss:?}: x {x}, mean {mean}");
            }
            if size == 1 {
                let robust_cost = |x: f64| -> f64 {
                    targets
                        .iter()
                        .map(|y| loss.evaluate((x - y) * (x - y)).rho)
                        .sum()
                };
                let (mut best, mut best_cost) = (f64::NAN, f64::INFINITY);
                for k in -20_000..=20_000 {
                    let x = f64::from(k) * 1e-6;
                    let c = robust_cost(x);
                    if c < best_cost {
                        (best, best_cost) = (x, c);
                    }
                }
                assert!(
                    (result.x[0] - best).abs() <= 2e-6,
                    "{loss:?}: solver {} against scan {best}",
                    result.x[0]
                );
            }
        }
    }
}

fn keep() -> OutlierOptions {
    OutlierOptions {
        handling: OutlierHandling::Keep,
        ..OutlierOptions::default()
    }
}

fn with_loss(loss: Loss, options: &IdentifyOptions) -> IdentifyOptions {
    IdentifyOptions {
        solver: LmOptions {
            loss,
            ..options.solver
        },
        ..options.clone()
    }
}

/// Least squares on the campaign without the rows `bad` (and their pairs), every shot kept:
/// the clean reference.
fn clean_reference(
    c: &common::Campaign,
    points: &[[f64; 3]],
    pairs: &[(usize, usize)],
    bad: &[usize],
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
        ..IdentifyOptions::default()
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

/// Masking and swamping with each robust loss and `outliers = "exclude"`, on a 120-point
/// campaign: two bad shots in one consecutive pair, two shots moved by one and the same
/// vector (their distance unchanged), all 1.5 to 3 mm off, and a 25 mm blunder. Every bad shot
/// is left out, at most one good shot besides, and the geometry is within 1.5 times (or
/// 0.01 mm / 0.001 deg more than) the worst parameter error of least squares on the campaign
/// without the bad shots.
#[test]
fn each_robust_loss_with_exclusion_finds_masked_shots_without_swamping() {
    let mut rng = common::rng(8401);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 120, SIGMA);
    let mut points = c.points.clone();
    common::spoil(&mut points, &[40, 41], &mut rng);
    let d = common::direction(&mut rng);
    let size = rng.random_range(1.5..3.0);
    for k in [70, 95] {
        for a in 0..3 {
            points[k][a] += size * d[a];
        }
    }
    let d = common::direction(&mut rng);
    for a in 0..3 {
        points[15][a] += 25.0 * d[a];
    }
    let bad = [15, 40, 41, 70, 95];
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    for (what, pairs) in [
        (
            "consecutive pairs",
            PairSelection::Consecutive.pairs(120).unwrap(),
        ),
        ("all pairs", PairSelection::All.pairs(120).unwrap()),
    ] {
        let reference = clean_reference(&c, &points, &pairs, &bad);
        let (mm0, deg0) =
            common::parameter_errors(&reference.geometry, &truth, &reference.selection);
        for loss in robust_losses() {
            let options = with_loss(loss, &IdentifyOptions::default());
            let result = identify(&Geometry::par4_nominal(), &campaign, &pairs, &options)
                .unwrap_or_else(|e| panic!("{what}, {loss:?}: {e}"))
                .identification;
            assert!(result.report.termination.converged(), "{what}, {loss:?}");
            let mut found: Vec<usize> = result
                .outliers
                .iter()
                .filter(|o| o.action == OutlierAction::Excluded)
                .map(|o| o.index)
                .collect();
            found.sort_unstable();
            let missed: Vec<usize> = bad.iter().copied().filter(|k| !found.contains(k)).collect();
            let good: Vec<usize> = found.iter().copied().filter(|k| !bad.contains(k)).collect();
            assert!(
                missed.is_empty(),
                "{what}, {loss:?}: missed {missed:?}, found {found:?}"
            );
            assert!(
                good.len() <= 1,
                "{what}, {loss:?}: good shots {good:?} left out"
            );
            let (mm, deg) = common::parameter_errors(&result.geometry, &truth, &result.selection);
            println!(
                "{what}, {}: {mm:.4} mm {deg:.5} deg; clean least squares {mm0:.4} mm {deg0:.5} deg",
                loss.name()
            );
            assert!(
                mm <= (1.5 * mm0).max(mm0 + 0.01) && deg <= (1.5 * deg0).max(deg0 + 0.001),
                "{what}, {loss:?}: {mm:.4} mm {deg:.5} deg against clean {mm0:.4} mm {deg0:.5} deg"
            );
        }
    }
}

/// The loss acts in every formulation and backend: with three shots 1.5 to 3 mm off and no
/// outlier test, the Cauchy loss minimises a cost below half the least-squares one (rho(s) <=
/// s, far below it for the bad shots) and brings the worst length error below half that of
/// least squares in distances with consecutive pairs (dense), all pairs (streamed), listed
/// pairs and positions. The inverse formulation's own least-squares fit these shots hardly
/// move (0.034 mm in this campaign, 0.027 mm with the loss, and a sum of squares of 0.022
/// mm^2): there the robust cost and the error must only be below those of least squares (with
/// the loss ignored they would be equal).
#[test]
fn a_robust_loss_acts_in_every_formulation() {
    let mut rng = common::rng(8501);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 80, SIGMA);
    let bad = [5, 22, 47];
    let mut points = c.points.clone();
    common::spoil(&mut points, &bad, &mut rng);
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    let listed: Vec<(usize, usize)> = (0..80).map(|k| (k, (k + 13) % 80)).collect();
    let base = IdentifyOptions {
        outliers: keep(),
        ..IdentifyOptions::default()
    };
    let cases = [
        (
            "distances, consecutive pairs",
            PairSelection::Consecutive.pairs(80).unwrap(),
            base.clone(),
        ),
        (
            "distances, all pairs, streamed",
            PairSelection::All.pairs(80).unwrap(),
            IdentifyOptions {
                distance_solver: DistanceSolver::Streamed,
                ..base.clone()
            },
        ),
        ("distances, listed pairs", listed, base.clone()),
        (
            "positions",
            PairSelection::Consecutive.pairs(80).unwrap(),
            IdentifyOptions {
                formulation: Formulation::Positions,
                ..base.clone()
            },
        ),
        (
            "inverse formulation",
            PairSelection::Consecutive.pairs(80).unwrap(),
            IdentifyOptions {
                formulation: Formulation::Ikm,
                ..base.clone()
            },
        ),
    ];
    for (what, pairs, options) in cases {
        let squared = identify(&Geometry::par4_nominal(), &campaign, &pairs, &options)
            .unwrap_or_else(|e| panic!("{what}: {e}"))
            .identification;
        let robust = identify(
            &Geometry::par4_nominal(),
            &campaign,
            &pairs,
            &with_loss(Loss::Cauchy { scale: 0.05 }, &options),
        )
        .unwrap_or_else(|e| panic!("{what}, cauchy: {e}"))
        .identification;
        assert!(robust.report.termination.converged(), "{what}");
        let (mm_squared, _) =
            common::parameter_errors(&squared.geometry, &truth, &squared.selection);
        let (mm_robust, _) = common::parameter_errors(&robust.geometry, &truth, &robust.selection);
        println!("{what}: least squares {mm_squared:.4} mm, cauchy {mm_robust:.4} mm");
        let (factor, cost_factor) = if what == "inverse formulation" {
            (1.0, 1.0)
        } else {
            (0.5, 0.5)
        };
        assert!(
            mm_robust < factor * mm_squared,
            "{what}: cauchy {mm_robust:.4} mm against least squares {mm_squared:.4} mm"
        );
        let (cost, cost_squared) = (
            robust.report.final_sum_of_squares,
            squared.report.final_sum_of_squares,
        );
        assert!(
            cost < cost_factor * cost_squared,
            "{what}: robust cost {cost} against the sum of squares {cost_squared}"
        );
    }
}

/// The streamed normal equations honour the loss as the dense Jacobian does: the same
/// Huber-loss identification of all pairs agrees to 1e-6 mm / 1e-8 rad, and so do the reported
/// standard deviations to 1e-6 relative.
#[test]
fn streamed_and_dense_agree_under_a_robust_loss() {
    let mut rng = common::rng(8601);
    let truth = common::random_truth(&mut rng, 3.0, 0.3);
    let c = common::campaign(&mut rng, truth, 60, SIGMA);
    let mut points = c.points.clone();
    common::spoil(&mut points, &[7, 33], &mut rng);
    let campaign = common::campaign_of(&c.joints, &points, &[]);
    let pairs = PairSelection::All.pairs(60).unwrap();
    let run = |distance_solver| {
        let options = IdentifyOptions {
            distance_solver,
            outliers: keep(),
            ..with_loss(Loss::Huber { scale: 0.05 }, &IdentifyOptions::default())
        };
        identify(&Geometry::par4_nominal(), &campaign, &pairs, &options)
            .unwrap()
            .identification
    };
    let (dense, streamed) = (run(DistanceSolver::Dense), run(DistanceSolver::Streamed));
    let (a, b) = (dense.geometry.to_vector(), streamed.geometry.to_vector());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        let tolerance = match parameter_kind(i) {
            ParameterKind::Length => 1e-6,
            ParameterKind::Angle => 1e-8,
        };
        assert!((x - y).abs() <= tolerance, "parameter {i}: {x} against {y}");
    }
    for (s, t) in dense.uncertainty.std.iter().zip(&streamed.uncertainty.std) {
        assert!((s - t).abs() <= 1e-6 * s, "std {s} against {t}");
    }
}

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

/// After a robust fit the standard deviations (from the IRLS weights at the solution) stay
/// honest: over 50 clean 60-point campaigns (random truth and tracker frame, the paper's
/// noise), the spread of (identified - true) / std is within [0.8, 1.25] for Huber and Cauchy,
/// consecutive and all pairs.
#[test]
fn standard_deviations_after_a_robust_fit_match_the_spread_of_the_errors() {
    let nominal = Geometry::par4_nominal();
    let scale = par4_identify::DEFAULT_LOSS_SCALE_MM;
    let cases = [
        (Loss::Huber { scale }, PairSelection::Consecutive),
        (Loss::Huber { scale }, PairSelection::All),
        (Loss::Cauchy { scale }, PairSelection::Consecutive),
        (Loss::Cauchy { scale }, PairSelection::All),
    ];
    let mut ratios: Vec<Vec<f64>> = vec![Vec::new(); cases.len()];
    for seed in 0..50 {
        let mut rng = common::rng(9100 + seed);
        let truth = common::random_truth(&mut rng, 3.0, 0.3);
        let c = common::campaign(&mut rng, truth, 60, SIGMA);
        let campaign = c.measured();
        let truth = truth.to_vector();
        for (case, (loss, selection)) in cases.iter().enumerate() {
            let pairs = selection.pairs(campaign.len()).unwrap();
            let options = IdentifyOptions {
                outliers: keep(),
                ..with_loss(*loss, &IdentifyOptions::default())
            };
            let found = identify(&nominal, &campaign, &pairs, &options)
                .unwrap_or_else(|e| panic!("seed {seed}, {loss:?} {selection:?}: {e}"))
                .identification;
            assert!(found.report.termination.converged(), "seed {seed}");
            let identified = found.geometry.to_vector();
            for (j, &i) in options.selection.indices().iter().enumerate() {
                let std = found.uncertainty.std[j];
                assert!(std > 0.0 && std.is_finite(), "seed {seed}: std {std}");
                ratios[case].push((identified[i] - truth[i]) / std);
            }
        }
    }
    for ((loss, selection), ratios) in cases.iter().zip(&mut ratios) {
        let spread = robust_spread(ratios);
        println!(
            "{} {selection:?}: spread of error / std {spread:.3}",
            loss.name()
        );
        assert!(
            (0.8..=1.25).contains(&spread),
            "{loss:?} {selection:?}: spread {spread}"
        );
    }
}

/// The Jacobian correction a dense problem receives keeps the zero pattern and is applied to
/// whole blocks: a 3-coordinate block with one large residual down-weights all three rows.
#[test]
fn a_three_coordinate_block_is_weighted_as_a_whole() {
    let loss = Loss::Huber { scale: 0.05 };
    let block = [1.0, 0.001, -0.002];
    let corrector = loss.corrector(&block);
    let mut column = [1.0, 1.0, 1.0];
    corrector.correct_column(&block, &mut column, 1);
    let s: f64 = block.iter().map(|v| v * v).sum();
    let w = loss.evaluate(s).first.sqrt();
    for v in column {
        assert!((v - w).abs() <= 1e-15, "{v} against {w}");
    }
    assert!(w < 0.3);
}
