//! What non-perfect forearm parallelograms change: the plate rotation omega and the
//! displacement of the measured reflector over the workspace, what a single reflector can see
//! of the 24 defects beyond the paper's 22 parameters, and the distance residuals left after a
//! paper-model calibration of robots with such defects (docs/extended-model.md, "Non-perfect
//! parallelograms").
//!
//! `cargo run --release -p par4-sim --example parallelogram [ROBOTS] [SIZE]` (default 5 robots,
//! defects of size 0.05: +-0.05 mm and +-0.05 deg).
//!
//! The robots: Table I's true geometry (`fixtures/table1_true.toml`) with the spacing and lever
//! arms of `fixtures/parallelogram/defects.toml` (illustrative values, not from a drawing) and
//! defects drawn uniformly in +-0.05 mm (rod and spacing differences) and +-0.05 deg (bar
//! directions), a size of ordinary machining and assembly tolerances. Campaigns: 120 poses
//! drawn uniformly in the workspace, the reflector measured with noise 0.015/sqrt(3) mm per
//! coordinate, identified from the nominal with the paper's 22 parameters; the same poses and
//! noise on the same robot with perfect parallelograms are the reference.

use std::path::PathBuf;

use nalgebra::DMatrix;
use par4_identify::{Campaign, IdentifyOptions, PairSelection, identify_distances};
use par4_model::{
    EXTENDED_PARAMETER_COUNT, Geometry, Joints, PARALLELOGRAM_PARAMETER_COUNT,
    PARALLELOGRAM_PARAMETER_NAMES, ParallelogramGeometry, ParameterKind, Pose, WorkspaceLimits,
    parallelogram_parameter_kind,
};

const NOISE_MM: f64 = 0.015 / 1.732_050_807_568_877_2;
const POINTS: usize = 120;

/// xorshift64* and Box-Muller: reproducible draws with no dependency on a generator's version.
struct Draws(u64);

impl Draws {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn symmetric(&mut self) -> f64 {
        2.0 * self.unit() - 1.0
    }
    fn gaussian(&mut self) -> f64 {
        let (a, b) = (self.unit().max(1e-300), self.unit());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

fn random_defects(
    template: &ParallelogramGeometry,
    size: f64,
    draws: &mut Draws,
) -> ParallelogramGeometry {
    let d: Vec<f64> = (0..PARALLELOGRAM_PARAMETER_COUNT)
        .map(|k| {
            let v = size * draws.symmetric();
            match parallelogram_parameter_kind(k) {
                ParameterKind::Length => v,
                ParameterKind::Angle => v.to_radians(),
            }
        })
        .collect();
    template.with_defect_vector(&d).expect("finite defects")
}

/// Poses drawn uniformly in the box of the workspace, kept when inside it.
fn workspace_poses(g: &Geometry, count: usize, draws: &mut Draws) -> Vec<Pose> {
    let model = g.kinematics();
    let mut poses = Vec::with_capacity(count);
    while poses.len() < count {
        let pose = Pose::from_degrees(
            300.0 * draws.symmetric(),
            -50.0 + 280.0 * draws.symmetric(),
            -425.0 + 225.0 * draws.symmetric(),
            45.0 * draws.symmetric(),
        );
        if model.in_workspace(&pose, &WorkspaceLimits::default()) {
            poses.push(pose);
        }
    }
    poses
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Over the workspace: |omega|, and the reflector's displacement from the point the same K with
/// perfect parallelograms puts it at, for the same joints, with its mean (a translation no
/// distance sees) removed.
/// |omega| is split into the plate's tilt out of the horizontal, |(omega_x, omega_y)|, and its
/// turn about z0, |omega_z| (all in deg).
#[allow(clippy::type_complexity)]
fn workspace_effect(
    g: &Geometry,
    poses: &[Pose],
) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let model = g.parallelogram_kinematics();
    let paper = g.kinematics();
    let reflector = g.parallelogram.expect("a parallelogram section").reflector;
    let (mut rotation, mut tilt, mut yaw, mut moved) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for pose in poses {
        let q = paper.ikm(pose).expect("inside the workspace");
        let Ok(plate) = model.fkm(&q, pose) else {
            continue;
        };
        let perfect = paper
            .fkm(&q, pose)
            .expect("inside the workspace")
            .position();
        let point = model.reflector_point(&plate);
        let w = plate.rotation;
        rotation.push(norm(w).to_degrees());
        tilt.push((w[0] * w[0] + w[1] * w[1]).sqrt().to_degrees());
        yaw.push(w[2].abs().to_degrees());
        moved.push(std::array::from_fn::<f64, 3, _>(|k| {
            point[k] - perfect[k] - reflector[k]
        }));
    }
    let mean: [f64; 3] =
        std::array::from_fn(|k| moved.iter().map(|m| m[k]).sum::<f64>() / moved.len() as f64);
    let total = moved.iter().map(|m| norm(*m)).collect();
    let varying = moved
        .iter()
        .map(|m| norm(std::array::from_fn(|k| m[k] - mean[k])))
        .collect();
    (rotation, tilt, yaw, total, varying)
}

/// A campaign of the reflector through `measure` at the joints that command `poses` on the
/// nominal, with tracker noise.
fn campaign(
    nominal: &Geometry,
    poses: &[Pose],
    measure: impl Fn(&Joints, &Pose) -> Option<[f64; 3]>,
    draws: &mut Draws,
) -> Campaign {
    let nominal_model = nominal.kinematics();
    let (mut joints, mut points) = (Vec::new(), Vec::new());
    for pose in poses {
        let Ok(q) = nominal_model.ikm(pose) else {
            continue;
        };
        let Some(p) = measure(&q, pose) else { continue };
        joints.push(q);
        points.push(std::array::from_fn(|k| p[k] + NOISE_MM * draws.gaussian()));
    }
    if joints.len() < poses.len() {
        println!(
            "  {} of {} poses left out: the nominal IKM or the robot's FKM failed",
            poses.len() - joints.len(),
            poses.len()
        );
    }
    if joints.len() % 2 == 1 {
        joints.pop();
        points.pop();
    }
    Campaign::new(joints, points).expect("a valid campaign")
}

/// The singular values of the distance Jacobian's defect columns after removing what the
/// paper's 22 columns explain, each defect scaled to its typical size and the whole divided by
/// sqrt(pairs): the rms change of the distances (mm) along each combination of typical-size
/// defects that the paper's parameters cannot absorb. Returns them (largest first) and the
/// weakest combination's three largest entries.
fn visibility(
    g: &Geometry,
    c: &Campaign,
    pairs: &[(usize, usize)],
    size: f64,
) -> (Vec<f64>, Vec<(&'static str, f64)>) {
    let model = g.parallelogram_kinematics();
    let selection = par4_identify::ParameterSelection::paper_default();
    let paper_columns = selection.indices().to_vec();
    let typical = |k: usize| match parallelogram_parameter_kind(k) {
        ParameterKind::Length => size,
        ParameterKind::Angle => size.to_radians(),
    };
    let mut sensitivities = Vec::new();
    for q in c.joints() {
        let plate = model.fkm_cold(q).expect("assembled");
        let to_point = model.reflector_jacobian_state();
        let dk = to_point
            * model
                .state_sensitivity_geometry(&plate, q)
                .expect("regular");
        let dp = to_point * model.state_sensitivity_defects(&plate, q).expect("regular");
        sensitivities.push((model.reflector_point(&plate), dk, dp));
    }
    let (n, m) = (paper_columns.len(), PARALLELOGRAM_PARAMETER_COUNT);
    let mut jk = DMatrix::<f64>::zeros(pairs.len(), n);
    let mut jp = DMatrix::<f64>::zeros(pairs.len(), m);
    for (row, &(a, b)) in pairs.iter().enumerate() {
        let (pa, ka, da) = &sensitivities[a];
        let (pb, kb, db) = &sensitivities[b];
        let d: [f64; 3] = std::array::from_fn(|k| pa[k] - pb[k]);
        let u = d.map(|x| x / norm(d));
        for (col, &index) in paper_columns.iter().enumerate() {
            assert!(index < EXTENDED_PARAMETER_COUNT);
            jk[(row, col)] = (0..3)
                .map(|k| u[k] * (ka[(k, index)] - kb[(k, index)]))
                .sum();
        }
        for col in 0..m {
            jp[(row, col)] = (0..3)
                .map(|k| u[k] * (da[(k, col)] - db[(k, col)]))
                .sum::<f64>()
                * typical(col);
        }
    }
    // Remove the span of the paper's columns (thin QR), then the SVD of what is left.
    let q = jk.qr().q();
    let residual = &jp - &q * (q.transpose() * &jp);
    let svd = residual.svd(false, true);
    let scale = (pairs.len() as f64).sqrt();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    let values = order
        .iter()
        .map(|&i| svd.singular_values[i] / scale)
        .collect();
    let weakest = order[m - 1];
    let v_t = svd.v_t.expect("requested");
    let mut entries: Vec<(&'static str, f64)> = (0..m)
        .map(|k| (PARALLELOGRAM_PARAMETER_NAMES[k], v_t[(weakest, k)]))
        .collect();
    entries.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    entries.truncate(3);
    (values, entries)
}

fn main() {
    let robots: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse().expect("ROBOTS: a count"))
        .unwrap_or(5);
    let size: f64 = std::env::args()
        .nth(2)
        .map(|a| a.parse().expect("SIZE: a number"))
        .unwrap_or(0.05);
    let nominal = Geometry::par4_nominal();
    let truth = Geometry::load(fixtures().join("table1_true.toml")).expect("Table I truth");
    let template = Geometry::load(fixtures().join("parallelogram/defects.toml"))
        .expect("parallelogram fixture")
        .parallelogram
        .expect("a parallelogram section");
    println!(
        "robots: Table I truth, spacing {} mm, reflector {:?} mm, plate joints {:?} mm; \
         defects uniform in +-{size} mm and +-{size} deg; {POINTS} points, noise {NOISE_MM:.5} mm per coordinate",
        template.chains[0].bar_spacing,
        template.reflector,
        template.chains.map(|c| c.plate_joint),
    );
    let mut draws = Draws(0x9E37_79B9_7F4A_7C15);
    let grid = workspace_poses(&truth, 2000, &mut draws);
    // Per robot: |omega| max, the reflector's displacement less its mean (rms, max), the rms
    // after calibration (all pairs: perfect, defects; consecutive: perfect, defects), and the
    // number of defect combinations above the noise.
    let mut summary: Vec<[f64; 12]> = Vec::new();
    for robot in 0..robots {
        let mut row = [f64::NAN; 12];
        let defects = random_defects(&template, size, &mut draws);
        let g = truth.with_parallelogram(Some(defects)).expect("valid");
        let (rotation, tilt, yaw, total, varying) = workspace_effect(&g, &grid);
        println!(
            "\nrobot {robot}: over {} workspace poses: |omega| rms {:.4} max {:.4} deg (tilt rms {:.4} max {:.4}, about z0 rms {:.4} max {:.4}); \
             reflector moved rms {:.4} max {:.4} mm, less its mean rms {:.4} max {:.4} mm",
            rotation.len(),
            rms(&rotation),
            max_abs(&rotation),
            rms(&tilt),
            max_abs(&tilt),
            rms(&yaw),
            max_abs(&yaw),
            rms(&total),
            max_abs(&total),
            rms(&varying),
            max_abs(&varying)
        );
        row[0] = max_abs(&rotation);
        row[1] = rms(&varying);
        row[2] = max_abs(&varying);
        row[8] = rms(&rotation);
        row[9] = max_abs(&tilt);
        row[10] = max_abs(&yaw);
        row[11] = rms(&tilt);
        let poses = workspace_poses(&truth, POINTS, &mut draws);
        let seed = draws.0;
        let model = g.parallelogram_kinematics();
        let defective = campaign(
            &nominal,
            &poses,
            |q, _| {
                let plate = model.fkm_cold(q).ok()?;
                Some(model.reflector_point(&plate))
            },
            &mut draws,
        );
        // The same poses and noise draws, the robot with perfect parallelograms.
        let mut same_noise = Draws(seed);
        let perfect_model = truth.kinematics();
        let perfect = campaign(
            &nominal,
            &poses,
            |q, _| {
                let p = perfect_model.fkm_cold(q).ok()?.position();
                Some(std::array::from_fn(|k| p[k] + template.reflector[k]))
            },
            &mut same_noise,
        );
        let selections = [
            ("all", PairSelection::All),
            ("consecutive", PairSelection::Consecutive),
        ];
        for (s, (label, selection)) in selections.into_iter().enumerate() {
            let campaigns = [("perfect", &perfect), ("defects", &defective)];
            for (t, (robot_label, c)) in campaigns.into_iter().enumerate() {
                let pairs = selection.pairs(c.len()).expect("pairs");
                match identify_distances(&nominal, c, &pairs, &IdentifyOptions::default()) {
                    Ok(r) => {
                        row[3 + 2 * s + t] = r.after.rms_mm;
                        println!(
                            "  {label:<11} pairs, {robot_label:<7}: {} points, distance errors after calibration rms {:.4} max {:.4} mm (before {:.3} / {:.3})",
                            c.len(),
                            r.after.rms_mm,
                            r.after.max_mm,
                            r.before.rms_mm,
                            r.before.max_mm
                        );
                    }
                    Err(e) => {
                        println!("  {label} pairs, {robot_label}: identification failed: {e}")
                    }
                }
            }
        }
        let pairs = PairSelection::All.pairs(defective.len()).expect("pairs");
        let (values, weakest) = visibility(&g, &defective, &pairs, size);
        let above = values.iter().filter(|v| **v > NOISE_MM).count();
        println!(
            "  visibility (all pairs, beyond the paper's 22): rms distance signature of the defect combinations, \
             largest {:.4} mm, median {:.5} mm, smallest {:.2e} mm; {above} of 24 larger than the noise per coordinate {NOISE_MM:.4} mm; \
             weakest combination mostly {weakest:?}",
            values[0],
            values[values.len() / 2],
            values[values.len() - 1],
        );
        row[7] = above as f64;
        summary.push(row);
    }
    let range = |k: usize| {
        let v: Vec<f64> = summary
            .iter()
            .map(|r| r[k])
            .filter(|x| x.is_finite())
            .collect();
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        format!("{lo:.4} - {hi:.4} (mean {mean:.4}, {} robots)", v.len())
    };
    println!("\nover the robots (min - max):");
    println!("  |omega| rms over the workspace (deg): {}", range(8));
    println!("  |omega| max over the workspace (deg): {}", range(0));
    println!("  tilt |(omega_x, omega_y)| rms (deg): {}", range(11));
    println!("  tilt |(omega_x, omega_y)| max (deg): {}", range(9));
    println!("  turn about z0 |omega_z| max (deg): {}", range(10));
    println!("  reflector moved, less its mean, rms (mm): {}", range(1));
    println!("  reflector moved, less its mean, max (mm): {}", range(2));
    println!(
        "  rms after calibration, all pairs, perfect (mm): {}",
        range(3)
    );
    println!(
        "  rms after calibration, all pairs, defects (mm): {}",
        range(4)
    );
    println!(
        "  rms after calibration, consecutive, perfect (mm): {}",
        range(5)
    );
    println!(
        "  rms after calibration, consecutive, defects (mm): {}",
        range(6)
    );
    println!(
        "  defect combinations with a signature larger than the noise per coordinate, of 24: {}",
        range(7)
    );
}
