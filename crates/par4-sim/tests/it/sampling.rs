//! The pose sampler and the measurement model.

use par4_identify::ParameterSelection;
use par4_model::Geometry;
use par4_sim::{
    NoiseModel, PAPER_REPEATABILITY_MM, PoseSampling, PoseSelection, RandomErrors, Scenario,
    Stream, TrackerPlacement, TrueGeometry, distance, draw_true_geometry, normalised_joint_extent,
    random_tracker_frame, sample_poses, simulate_campaign, stream_rng, table1_true_geometry,
};
use proptest::prelude::*;

fn fixtures() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

#[test]
fn table1_geometry_matches_the_fixture() {
    let fixture = Geometry::load(fixtures().join("table1_true.toml")).unwrap();
    let ours = table1_true_geometry();
    for (a, b) in ours.to_vector().iter().zip(fixture.to_vector()) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// Whatever the true errors and the seed, a sampled pose is inside the limits for the
    /// nominal at the commanded pose and for the true robot at the pose it reaches, and the
    /// cold FKM of both geometries computes it.
    #[test]
    fn sampled_poses_are_usable_and_fkm_able_under_both_geometries(
        seed in any::<u64>(),
        length_mm in 0.0..4.0_f64,
        angle_deg in 0.0..0.4_f64,
        boundary in any::<bool>(),
    ) {
        let nominal = Geometry::par4_nominal();
        let errors = RandomErrors { length_mm, angle_deg, parameters: ParameterSelection::paper_default(), tilt_deg: 0.0, h_mm: None };
        let truth = draw_true_geometry(&nominal, &TrueGeometry::Random(errors), &mut stream_rng(seed, Stream::TrueGeometry)).unwrap();
        let sampling = PoseSampling::default();
        let selection = if boundary { PoseSelection::default() } else { PoseSelection::Uniform };
        let (n, t) = (nominal.kinematics(), truth.kinematics());
        let poses = sample_poses(&n, &t, &sampling, &selection, 8, &mut stream_rng(seed, Stream::CalibrationPoses)).unwrap();
        prop_assert_eq!(poses.len(), 8);
        let limits = sampling.limits;
        for p in &poses {
            for q in p.joints.0 {
                prop_assert!((limits.joint_min..=limits.joint_max).contains(&q), "joint {q} outside");
            }
            prop_assert!(n.in_workspace(&p.commanded, &limits));
            prop_assert!(t.in_workspace(&p.real, &limits));
            let back = n.fkm_cold(&p.joints).unwrap();
            prop_assert!(distance(back.position(), p.commanded.position()) < 1e-6);
            prop_assert!((back.theta - p.commanded.theta).abs() < 1e-8);
            let real = t.fkm_cold(&p.joints).unwrap();
            prop_assert!(distance(real.position(), p.real.position()) < 1e-9);
            // The joints are what the controller sends: the nominal IKM of the command.
            let q = n.ikm(&p.commanded).unwrap();
            prop_assert_eq!(q, p.joints);
            if boundary {
                prop_assert!(normalised_joint_extent(&p.joints, &limits) >= 0.8);
            }
        }
    }
}

#[test]
fn boundary_poses_have_a_joint_in_the_outer_band_and_uniform_ones_not_always() {
    let nominal = Geometry::par4_nominal();
    let truth = table1_true_geometry();
    let (n, t) = (nominal.kinematics(), truth.kinematics());
    let sampling = PoseSampling::default();
    let extents = |selection: PoseSelection| -> Vec<f64> {
        sample_poses(
            &n,
            &t,
            &sampling,
            &selection,
            200,
            &mut stream_rng(5, Stream::CalibrationPoses),
        )
        .unwrap()
        .iter()
        .map(|p| normalised_joint_extent(&p.joints, &sampling.limits))
        .collect()
    };
    let boundary = extents(PoseSelection::Boundary {
        outer_fraction: 0.2,
    });
    assert!(
        boundary.iter().all(|e| (0.8..=1.0).contains(e)),
        "{boundary:?}"
    );
    let uniform = extents(PoseSelection::Uniform);
    let inner = uniform.iter().filter(|&&e| e < 0.8).count();
    assert!(
        inner > 50,
        "only {inner} of 200 uniform poses have all joints inside +-36 deg"
    );
}

#[test]
fn an_impossible_band_is_an_error_not_a_hang() {
    let nominal = Geometry::par4_nominal();
    let n = nominal.kinematics();
    let mut sampling = PoseSampling::default();
    // A box above the motors: nothing there is reachable.
    sampling.bounds.z_mm = [100.0, 200.0];
    sampling.max_attempts_per_pose = 50;
    let e = sample_poses(
        &n,
        &n,
        &sampling,
        &PoseSelection::Uniform,
        4,
        &mut stream_rng(1, Stream::CalibrationPoses),
    )
    .unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("found 0 of 4 poses in 200 attempts"),
        "{text}"
    );
}

#[test]
fn tracker_frames_are_rotations_at_the_asked_distance() {
    let placement = TrackerPlacement {
        distance_mm: [2000.0, 3000.0],
    };
    let mut rng = stream_rng(9, Stream::TrackerFrame);
    for _ in 0..50 {
        let f = random_tracker_frame(&placement, &mut rng);
        let r = f.rotation;
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        let d = f.translation.norm();
        assert!((2000.0..=3000.0).contains(&d), "{d}");
    }
}

fn campaign_with(noise: NoiseModel, points: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let scenario = Scenario {
        true_geometry: TrueGeometry::Fixed(table1_true_geometry()),
        noise,
        plan: par4_sim::MeasurementPlan {
            points,
            ..Default::default()
        },
        ..Default::default()
    };
    let c = simulate_campaign(&scenario, &table1_true_geometry(), seed).unwrap();
    let back = c.tracker_frame.inverse();
    let seen: Vec<[f64; 3]> = c.measured.iter().map(|m| back.apply(*m)).collect();
    let real = c.poses.iter().map(|p| p.real.position()).collect();
    (seen, real)
}

#[test]
fn repeatability_stays_in_its_cube_and_fills_it() {
    let a = PAPER_REPEATABILITY_MM;
    let (seen, real) = campaign_with(
        NoiseModel {
            tracker_sigma_mm: 0.0,
            repeatability_mm: a,
            ..NoiseModel::default()
        },
        200,
        4,
    );
    let mut largest = 0.0_f64;
    for (s, r) in seen.iter().zip(&real) {
        for k in 0..3 {
            let d = (s[k] - r[k]).abs();
            assert!(d <= a + 1e-9, "coordinate error {d} beyond {a}");
            largest = largest.max(d);
        }
        assert!(distance(*s, *r) <= 0.4 + 1e-9);
    }
    // 600 uniform draws: the largest is beyond 0.99 a unless the draw is not uniform on [-a, a].
    assert!(largest > 0.99 * a, "{largest} vs {a}");
}

#[test]
fn tracker_noise_has_the_asked_standard_deviation() {
    let sigma = 0.01;
    let (seen, real) = campaign_with(
        NoiseModel {
            tracker_sigma_mm: sigma,
            repeatability_mm: 0.0,
            ..NoiseModel::default()
        },
        400,
        6,
    );
    let errors: Vec<f64> = seen
        .iter()
        .zip(&real)
        .flat_map(|(s, r)| (0..3).map(move |k| s[k] - r[k]))
        .collect();
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // 1200 samples: the sample standard deviation is within 6 % of sigma with probability
    // beyond 0.999, and the mean within 4 sigma / sqrt(n).
    assert!((std / sigma - 1.0).abs() < 0.06, "std {std}");
    assert!(mean.abs() < 4.0 * sigma / n.sqrt(), "mean {mean}");
}

#[test]
fn a_fixed_true_geometry_is_used_as_is_and_a_random_one_stays_within_its_sizes() {
    let nominal = Geometry::par4_nominal();
    let fixed = table1_true_geometry();
    let got = draw_true_geometry(
        &nominal,
        &TrueGeometry::Fixed(fixed),
        &mut stream_rng(1, Stream::TrueGeometry),
    )
    .unwrap();
    assert_eq!(got, fixed);
    let selection = ParameterSelection::from_names(&["arm0", "q_offset2", "h"]).unwrap();
    let errors = RandomErrors {
        length_mm: 2.0,
        angle_deg: 0.5,
        parameters: selection.clone(),
        tilt_deg: 0.0,
        h_mm: None,
    };
    let g = draw_true_geometry(
        &nominal,
        &TrueGeometry::Random(errors),
        &mut stream_rng(1, Stream::TrueGeometry),
    )
    .unwrap();
    let (k, k0) = (g.to_vector(), nominal.to_vector());
    for i in 0..k.len() {
        let d = k[i] - k0[i];
        if selection.indices().contains(&i) {
            let size = if i == 18 { 0.5_f64.to_radians() } else { 2.0 };
            assert!(d.abs() <= size && d != 0.0, "parameter {i}: {d}");
        } else {
            assert_eq!(d, 0.0, "parameter {i} changed");
        }
    }
}

/// The default sampling box must hold the whole usable workspace of the nominal robot, or the
/// sampler would silently cut it: no usable pose of a much larger box lies outside it.
#[test]
fn the_default_box_contains_the_usable_workspace() {
    use rand::RngExt;
    let model = Geometry::par4_nominal().kinematics();
    let sampling = PoseSampling::default();
    let b = sampling.bounds;
    let mut rng = stream_rng(1, Stream::CalibrationPoses);
    let mut draw = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
    let mut usable = 0;
    for _ in 0..200_000 {
        let p = par4_model::Pose::new(
            draw(-700.0, 700.0),
            draw(-750.0, 650.0),
            draw(-1000.0, 300.0),
            draw(b.theta_deg[0], b.theta_deg[1]).to_radians(),
        );
        if model.in_workspace(&p, &sampling.limits) {
            usable += 1;
            let inside = |v: f64, r: [f64; 2]| (r[0]..=r[1]).contains(&v);
            assert!(
                inside(p.x, b.x_mm) && inside(p.y, b.y_mm) && inside(p.z, b.z_mm),
                "usable pose {p:?} outside the default box"
            );
        }
    }
    assert!(usable > 1000, "only {usable} usable poses drawn");
}
