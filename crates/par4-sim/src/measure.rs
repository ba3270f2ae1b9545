//! The laser tracker: its random placement, and the noise on each measured point. Also the
//! random streams of a run.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use par4_identify::RigidTransform;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::{NoiseModel, TrackerPlacement};

/// The seed of run `run` of a study with master seed `seed`: two rounds of SplitMix64, so that
/// neighbouring seeds and runs give unrelated streams. A run's numbers depend only on this,
/// never on the thread that computes it.
pub fn run_seed(seed: u64, run: usize) -> u64 {
    splitmix64(splitmix64(seed) ^ (run as u64).wrapping_mul(0xD1B5_4A32_D192_ED03))
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What each random stream of a run is used for. Each purpose has its own ChaCha stream, so
/// that changing one part of a study (say the repeatability) leaves the numbers drawn for the
/// others (the poses, the true errors) unchanged: studies that differ in one setting compare
/// like with like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// The error vector dK of a random true geometry.
    TrueGeometry = 1,
    /// The calibration poses.
    CalibrationPoses = 2,
    /// The tracker placement.
    TrackerFrame = 3,
    /// Repeatability of the calibration measurements.
    CalibrationRepeatability = 4,
    /// Tracker noise of the calibration measurements.
    CalibrationNoise = 5,
    /// The noise-free accuracy-check poses.
    AccuracyPoses = 6,
    /// The validation poses (absolute accuracy).
    ValidationPoses = 7,
    /// Repeatability of the validation measurements.
    ValidationRepeatability = 8,
    /// Tracker noise of the validation measurements.
    ValidationNoise = 9,
    /// Which calibration shots carry a gross error, and the errors.
    GrossErrors = 10,
}

/// The generator of `stream` for a run seed (see [`run_seed`]).
pub fn stream_rng(run_seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(run_seed);
    rng.set_stream(stream as u64);
    rng
}

/// A tracker frame: a rotation uniform over SO(3) (a normalised 4-D Gaussian is a uniform unit
/// quaternion) and the robot origin at a uniform distance in `placement.distance_mm`, in a
/// uniform direction. Maps base-frame points into the tracker frame.
pub fn random_tracker_frame(placement: &TrackerPlacement, rng: &mut ChaCha8Rng) -> RigidTransform {
    let mut gaussian = || -> f64 { StandardNormal.sample(rng) };
    let q = Quaternion::new(gaussian(), gaussian(), gaussian(), gaussian());
    let direction = Vector3::new(gaussian(), gaussian(), gaussian());
    // A zero draw has probability zero; fall back to fixed axes rather than dividing by it.
    let rotation: Matrix3<f64> = if q.norm() > 1e-12 {
        UnitQuaternion::from_quaternion(q)
            .to_rotation_matrix()
            .into_inner()
    } else {
        Matrix3::identity()
    };
    let direction = if direction.norm() > 1e-12 {
        direction.normalize()
    } else {
        Vector3::x()
    };
    let [lo, hi] = placement.distance_mm;
    let distance = lo + (hi - lo) * rng.random::<f64>();
    RigidTransform {
        rotation,
        translation: direction * distance,
    }
}

/// Turns the point the robot reached into what the tracker reports.
#[derive(Debug, Clone)]
pub(crate) struct Tracker<'a> {
    pub(crate) frame: &'a RigidTransform,
    pub(crate) noise: NoiseModel,
}

impl Tracker<'_> {
    /// `real` (base frame) moved by the repeatability error (uniform per base coordinate),
    /// mapped into the tracker frame, plus Gaussian tracker noise per tracker coordinate.
    /// Both draws always happen, even at zero size, so the streams stay aligned across studies.
    pub(crate) fn measure(
        &self,
        real: [f64; 3],
        repeatability: &mut ChaCha8Rng,
        noise: &mut ChaCha8Rng,
    ) -> [f64; 3] {
        let a = self.noise.repeatability_mm;
        let reached: [f64; 3] =
            std::array::from_fn(|k| real[k] + a * (2.0 * repeatability.random::<f64>() - 1.0));
        let seen = self.frame.apply(reached);
        std::array::from_fn(|k| {
            let n: f64 = StandardNormal.sample(noise);
            seen[k] + self.noise.tracker_sigma_mm * n
        })
    }
}

/// Moves `round(fraction * len)` shots of `measured`, drawn at random, by a gross error of
/// size uniform in `size_mm` in a uniformly random direction; returns their rows, ascending.
pub(crate) fn add_gross_errors(
    measured: &mut [[f64; 3]],
    fraction: f64,
    size_mm: [f64; 2],
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    let count = ((fraction * measured.len() as f64).round() as usize).min(measured.len());
    let mut rows: Vec<usize> = (0..measured.len()).collect();
    // A partial Fisher-Yates shuffle: the first `count` are a uniform sample.
    for i in 0..count {
        let j = rng.random_range(i..rows.len());
        rows.swap(i, j);
    }
    let mut bad = rows[..count].to_vec();
    bad.sort_unstable();
    for &k in &bad {
        let size = size_mm[0] + (size_mm[1] - size_mm[0]) * rng.random::<f64>();
        let direction = loop {
            let v: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(rng));
            let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if norm > 1e-9 {
                break v.map(|c| c / norm);
            }
        };
        for c in 0..3 {
            measured[k][c] += size * direction[c];
        }
    }
    bad
}
