//! A small campaign simulator for the identification tests (par4-sim sits above this crate, so
//! the tests carry their own): a true geometry, a random tracker frame and measured points.

#![allow(dead_code)]

use par4_identify::{ParameterSelection, RigidTransform};
use par4_model::{
    Geometry, Joints, PARAMETER_COUNT, ParameterKind, Pose, WorkspaceLimits, parameter_kind,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

/// A simulated campaign.
pub struct Campaign {
    pub truth: Geometry,
    pub joints: Vec<Joints>,
    pub points: Vec<[f64; 3]>,
    /// Robot frame to tracker frame: `points[k]` is `frame.apply(true position) + noise`.
    pub frame: RigidTransform,
}

impl Campaign {
    /// The measurements as identification takes them.
    pub fn measured(&self) -> par4_identify::Campaign {
        campaign_of(&self.joints, &self.points, &[])
    }
}

/// A validated campaign of these rows; `ids` empty for none.
pub fn campaign_of(
    joints: &[Joints],
    points: &[[f64; 3]],
    ids: &[Option<String>],
) -> par4_identify::Campaign {
    let ids = if ids.is_empty() {
        vec![None; joints.len()]
    } else {
        ids.to_vec()
    };
    par4_identify::Campaign::with_ids(joints.to_vec(), points.to_vec(), ids)
        .expect("finite rows of equal counts")
}

/// The nominal with the 22 identified parameters moved uniformly within +-`mm` and +-`deg`.
pub fn random_truth(rng: &mut ChaCha8Rng, mm: f64, deg: f64) -> Geometry {
    let selection = par4_identify::ParameterSelection::paper_default();
    let mut k = Geometry::par4_nominal().to_vector();
    for &i in selection.indices() {
        let u: f64 = rng.random_range(-1.0..1.0);
        k[i] += match parameter_kind(i) {
            ParameterKind::Length => mm * u,
            ParameterKind::Angle => deg.to_radians() * u,
        };
    }
    assert_eq!(k.len(), PARAMETER_COUNT);
    Geometry::from_vector(&k).unwrap()
}

/// `count` poses well inside the workspace of both geometries (joints within +-40 deg, away
/// from singularities), measured by a tracker in a random frame with Gaussian noise `sigma`
/// per coordinate.
pub fn campaign(rng: &mut ChaCha8Rng, truth: Geometry, count: usize, sigma: f64) -> Campaign {
    let nominal = Geometry::par4_nominal().kinematics();
    let real = truth.kinematics();
    let limits = WorkspaceLimits {
        joint_min: -40f64.to_radians(),
        joint_max: 40f64.to_radians(),
        max_parallel_condition: 30.0,
        min_serial_margin: 0.3,
    };
    let frame = random_frame(rng);
    let mut joints = Vec::with_capacity(count);
    let mut points = Vec::with_capacity(count);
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
        let Ok(pose) = real.fkm_cold(&q) else {
            continue;
        };
        if !real.in_workspace(&pose, &limits) {
            continue;
        }
        joints.push(q);
        points.push(measure(rng, &frame, pose.position(), sigma));
    }
    Campaign {
        truth,
        joints,
        points,
        frame,
    }
}

/// A tracker frame anywhere around the robot, turned by up to 3 rad about z and 0.3 rad about
/// the other axes.
pub fn random_frame(rng: &mut ChaCha8Rng) -> RigidTransform {
    RigidTransform::from_euler_zyx(
        rng.random_range(-3.0..3.0),
        rng.random_range(-0.3..0.3),
        rng.random_range(-0.3..0.3),
        [
            rng.random_range(-3000.0..3000.0),
            rng.random_range(-3000.0..3000.0),
            rng.random_range(-500.0..500.0),
        ],
    )
}

/// The tracker's reading of a robot-frame position: in its frame, with Gaussian noise `sigma`
/// per coordinate (no draw when sigma is 0).
pub fn measure(
    rng: &mut ChaCha8Rng,
    frame: &RigidTransform,
    position: [f64; 3],
    sigma: f64,
) -> [f64; 3] {
    let mut p = frame.apply(position);
    if sigma > 0.0 {
        let noise = Normal::new(0.0, sigma).unwrap();
        for c in &mut p {
            *c += noise.sample(rng);
        }
    }
    p
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// `count` poses sampled in the workspace of the true robot (Table I's joint range and the
/// default singularity limits), with the joints its own IKM gives: how a simulation that knows
/// the truth, or a robot driven by a corrected controller, would produce them. The nominal
/// cannot assemble some of them. Tracker points in a random frame with Gaussian noise `sigma`
/// per coordinate.
pub fn campaign_over_true_workspace(
    rng: &mut ChaCha8Rng,
    truth: Geometry,
    count: usize,
    sigma: f64,
) -> Campaign {
    let real = truth.kinematics();
    let limits = WorkspaceLimits::default();
    let frame = random_frame(rng);
    let mut joints = Vec::with_capacity(count);
    let mut points = Vec::with_capacity(count);
    while joints.len() < count {
        let pose = Pose::from_degrees(
            rng.random_range(-400.0..400.0),
            rng.random_range(-430.0..330.0),
            rng.random_range(-750.0..-150.0),
            rng.random_range(-45.0..45.0),
        );
        if !real.in_workspace(&pose, &limits) {
            continue;
        }
        // Only poses in the assembly mode the FKM convention follows from home.
        let q = real.ikm(&pose).unwrap();
        let Ok(back) = real.fkm_cold(&q) else {
            continue;
        };
        if (back.position()[0] - pose.x).abs() + (back.theta - pose.theta).abs() > 1e-6 {
            continue;
        }
        joints.push(q);
        points.push(measure(rng, &frame, pose.position(), sigma));
    }
    Campaign {
        truth,
        joints,
        points,
        frame,
    }
}

/// Largest error of the identified parameters, (mm, deg).
pub fn parameter_errors(
    identified: &Geometry,
    truth: &Geometry,
    selection: &ParameterSelection,
) -> (f64, f64) {
    let (a, b) = (identified.to_vector(), truth.to_vector());
    let mut worst = (0.0_f64, 0.0_f64);
    for &i in selection.indices() {
        let e = (a[i] - b[i]).abs();
        match parameter_kind(i) {
            ParameterKind::Length => worst.0 = worst.0.max(e),
            ParameterKind::Angle => worst.1 = worst.1.max(e.to_degrees()),
        }
    }
    worst
}

/// A unit vector in a uniformly random direction.
pub fn direction(rng: &mut ChaCha8Rng) -> [f64; 3] {
    loop {
        let v: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(rng));
        let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if norm > 1e-9 {
            return v.map(|c| c / norm);
        }
    }
}

/// Moves the points of `rows` by 1.5 to 3 mm in random directions.
pub fn spoil(points: &mut [[f64; 3]], rows: &[usize], rng: &mut ChaCha8Rng) {
    for &k in rows {
        let size = rng.random_range(1.5..3.0);
        let d = direction(rng);
        for c in 0..3 {
            points[k][c] += size * d[c];
        }
    }
}
