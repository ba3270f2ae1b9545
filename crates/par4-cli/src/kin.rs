//! `par4 ikm`, `par4 fkm` and `par4 compensate`: kinematics of CSV files.
//!
//! Each command returns its whole standard output as a string: a failure on any row returns
//! an error instead, so a truncated table never reaches stdout looking complete.

use std::f64::consts::{PI, TAU};
use std::path::Path;

use anyhow::anyhow;
use par4_identify::{CsvTable, NumericColumns, read_numeric_columns};
use par4_model::{Geometry, Joints, ModelError, ParallelogramKinematics, Pose};

use crate::exit::CliError;

const POSE_COLUMNS: [&str; 4] = ["x", "y", "z", "theta"];
const JOINT_COLUMNS: [&str; 4] = ["q0", "q1", "q2", "q3"];

/// The largest round-trip error `par4 compensate` accepts, as a length at the plate (mm).
pub const ROUND_TRIP_TOLERANCE_MM: f64 = 1e-9;

/// Loads a geometry file; the model's errors already name the file and the key.
pub fn load_geometry(path: &Path) -> Result<Geometry, CliError> {
    Geometry::load(path)
        .map_err(|e| CliError::input(anyhow::Error::new(e).context("cannot load the geometry")))
}

/// The kinematics of a geometry file: with a `[parallelogram]` section the model of its
/// non-perfect parallelograms (poses are B'_0 and theta, as in the paper's model; the plate's
/// small defect rotation omega follows from the joints and is not commanded), without one
/// exactly the paper's (with the tilts).
fn load_model(path: &Path) -> Result<ParallelogramKinematics, CliError> {
    Ok(load_geometry(path)?.parallelogram_kinematics())
}

fn read_poses(path: &Path) -> Result<(NumericColumns<4>, Vec<Pose>), CliError> {
    let table = read_numeric_columns(path, POSE_COLUMNS).map_err(CliError::input)?;
    let poses = table
        .rows
        .iter()
        .map(|r| Pose::from_degrees(r[0], r[1], r[2], r[3]))
        .collect();
    Ok((table, poses))
}

/// The IKM of every pose; a failure names the row of the first pose that failed.
fn ikm_rows(
    model: &ParallelogramKinematics,
    table: &NumericColumns<4>,
    poses: &[Pose],
) -> Result<Vec<Joints>, CliError> {
    let mut joints = vec![Joints::default(); poses.len()];
    let mut rotations = vec![[0.0; 3]; poses.len()];
    model
        .ikm_batch(poses, &mut joints, &mut rotations)
        .map_err(|e| match e {
            ModelError::Batch { index, source } => {
                CliError::input(anyhow!("{}: {source}", table.at(index)))
            }
            other => CliError::input(anyhow!("{}: {other}", table.source)),
        })?;
    Ok(joints)
}

fn joints_csv(joints: &[Joints]) -> String {
    let mut out = CsvTable::new(JOINT_COLUMNS);
    for q in joints {
        out.numbers(q.to_degrees());
    }
    out.finish()
}

/// `par4 ikm`: joint readings (deg) for the poses of `poses_file` (mm, deg).
pub fn ikm(params: &Path, poses_file: &Path) -> Result<String, CliError> {
    let model = load_model(params)?;
    let (table, poses) = read_poses(poses_file)?;
    let joints = ikm_rows(&model, &table, &poses)?;
    tracing::info!("ikm: {} poses from {}", poses.len(), table.source);
    Ok(joints_csv(&joints))
}

/// `par4 fkm`: poses (mm, deg) for the joint readings of `joints_file` (deg), each found by
/// continuation from the home pose, or by Newton from the matching row of `guess_file`.
pub fn fkm(
    params: &Path,
    joints_file: &Path,
    guess_file: Option<&Path>,
) -> Result<String, CliError> {
    let model = load_model(params)?;
    let table = read_numeric_columns(joints_file, JOINT_COLUMNS).map_err(CliError::input)?;
    let guesses = match guess_file {
        Some(path) => {
            let (guess_table, guesses) = read_poses(path)?;
            if guesses.len() != table.rows.len() {
                return Err(CliError::input(anyhow!(
                    "{} has {} rows but {} has {}: --guess needs one pose per joint row",
                    guess_table.source,
                    guesses.len(),
                    table.source,
                    table.rows.len()
                )));
            }
            Some(guesses)
        }
        None => None,
    };
    let mut out = CsvTable::new(POSE_COLUMNS);
    for (index, row) in table.rows.iter().enumerate() {
        let joints = Joints::from_degrees(*row);
        let pose = match &guesses {
            Some(g) => model.fkm(&joints, &g[index]),
            None => model.fkm_cold(&joints),
        }
        .map(|plate| plate.pose)
        .map_err(|e| fkm_row_error(&e, &table.at(index)))?;
        out.numbers([pose.x, pose.y, pose.z, pose.theta.to_degrees()]);
    }
    tracing::info!(
        "fkm: {} joint rows from {} ({} start)",
        table.rows.len(),
        table.source,
        if guesses.is_some() { "warm" } else { "cold" }
    );
    Ok(out.finish())
}

/// The error of `par4 fkm` at a row, naming it (`at`, `file:line`). Joints that the geometry
/// cannot assemble are the row's fault (exit 1); a cold FKM answer refused by its own checks
/// ([`ModelError::ColdFkmRefused`]) is a failure of the computation on an accepted row
/// (exit 2), never a pose printed as if it were right.
fn fkm_row_error(error: &ModelError, at: &str) -> CliError {
    let message = anyhow!("{at}: {error}");
    if matches!(error, ModelError::ColdFkmRefused { .. }) {
        CliError::numerical(message)
    } else {
        CliError::input(message)
    }
}

/// The worst round-trip errors of `par4 compensate`.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundTrip {
    /// Largest distance between a pose and the FKM of its commands (mm).
    pub position_mm: f64,
    /// Largest plate-angle difference (deg).
    pub theta_deg: f64,
    /// The largest of `position error` and `h * theta error` over the rows (mm).
    pub worst: f64,
    /// `file:line` of the row with the largest error.
    pub worst_at: String,
    /// Number of poses checked.
    pub count: usize,
}

fn round_trip(
    model: &ParallelogramKinematics,
    table: &NumericColumns<4>,
    poses: &[Pose],
    joints: &[Joints],
) -> Result<RoundTrip, CliError> {
    let h = model.perfect().geometry().h;
    let mut trip = RoundTrip {
        position_mm: 0.0,
        theta_deg: 0.0,
        worst: 0.0,
        worst_at: table.at(0),
        count: poses.len(),
    };
    for (index, (pose, q)) in poses.iter().zip(joints).enumerate() {
        let back = model
            .fkm(q, pose)
            .map_err(|e| CliError::input(anyhow!("{}: round trip: {e}", table.at(index))))?
            .pose;
        let position =
            ((back.x - pose.x).powi(2) + (back.y - pose.y).powi(2) + (back.z - pose.z).powi(2))
                .sqrt();
        // FKM does not wrap theta, but a pose given as 350 deg and found at -10 deg is the same.
        let theta = ((back.theta - pose.theta + PI).rem_euclid(TAU) - PI).abs();
        trip.position_mm = trip.position_mm.max(position);
        trip.theta_deg = trip.theta_deg.max(theta.to_degrees());
        // The same measure as the FKM stopping test: a plate rotation moves B'2 by h * dtheta.
        let worst = position.max(h * theta);
        // A NaN error must become the worst one, not be skipped by the comparison.
        if worst.is_nan() || worst > trip.worst {
            trip.worst = worst;
            trip.worst_at = table.at(index);
        }
    }
    Ok(trip)
}

/// `par4 compensate`: the commands that bring a robot of geometry `params` to the poses, checked
/// by a round trip through the FKM of the same geometry. Returns the commands and the check;
/// a round trip beyond [`ROUND_TRIP_TOLERANCE_MM`] is a numerical failure.
pub fn compensate(params: &Path, poses_file: &Path) -> Result<(String, RoundTrip), CliError> {
    let model = load_model(params)?;
    let (table, poses) = read_poses(poses_file)?;
    let joints = ikm_rows(&model, &table, &poses)?;
    let trip = round_trip(&model, &table, &poses, &joints)?;
    Ok((joints_csv(&joints), trip))
}

impl RoundTrip {
    /// The summary line printed to stderr.
    pub fn summary(&self) -> String {
        format!(
            "round trip: max position error {:.3e} mm, max theta error {:.3e} deg over {} poses",
            self.position_mm, self.theta_deg, self.count
        )
    }

    /// Fails when the worst error exceeds [`ROUND_TRIP_TOLERANCE_MM`].
    pub fn check(&self) -> Result<(), CliError> {
        if self.worst <= ROUND_TRIP_TOLERANCE_MM {
            return Ok(());
        }
        Err(CliError::numerical(anyhow!(
            "{}: round trip error {:.3e} mm (position, or h * theta) exceeds {:e} mm: \
             the IKM and FKM of this geometry disagree",
            self.worst_at,
            self.worst,
            ROUND_TRIP_TOLERANCE_MM
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exit::ExitKind;

    /// With parallelogram defects, `compensate` gives the joints that put B'_0 where asked
    /// under the model of those parallelograms (its round trip within tolerance), which differ
    /// from the paper's IKM by what the defects move; `fkm` of those joints gives the poses
    /// back, and `ikm` the same joints.
    #[test]
    fn compensation_models_the_parallelogram_defects() {
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
        let params = fixtures.join("parallelogram/defects.toml");
        let dir = std::env::temp_dir().join(format!("par4-kin-defects-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let poses_file = dir.join("poses.csv");
        std::fs::write(
            &poses_file,
            "x,y,z,theta\n0,0,-500,0\n120,-80,-560,15\n-150,60,-420,-25\n",
        )
        .unwrap();
        let (commands, trip) = compensate(&params, &poses_file).unwrap();
        trip.check().unwrap();
        assert_eq!(trip.count, 3);
        let joints_file = dir.join("joints.csv");
        std::fs::write(&joints_file, &commands).unwrap();
        assert_eq!(ikm(&params, &poses_file).unwrap(), commands);
        let back = fkm(&params, &joints_file, None).unwrap();
        let paper = load_geometry(&params).unwrap().kinematics();
        let rows = |text: &str| -> Vec<[f64; 4]> {
            text.lines()
                .skip(1)
                .map(|l| {
                    let v: Vec<f64> = l.split(',').map(|c| c.parse().unwrap()).collect();
                    [v[0], v[1], v[2], v[3]]
                })
                .collect()
        };
        let asked = [
            [0.0, 0.0, -500.0, 0.0],
            [120.0, -80.0, -560.0, 15.0],
            [-150.0, 60.0, -420.0, -25.0],
        ];
        let mut moved = 0.0_f64;
        for ((pose, q), found) in asked.iter().zip(rows(&commands)).zip(rows(&back)) {
            for c in 0..3 {
                assert!(
                    (found[c] - pose[c]).abs() < 1e-8,
                    "{found:?} against {pose:?}"
                );
            }
            assert!(
                (found[3] - pose[3]).abs() < 1e-8,
                "{found:?} against {pose:?}"
            );
            let by_paper = paper
                .ikm(&Pose::from_degrees(pose[0], pose[1], pose[2], pose[3]))
                .unwrap()
                .to_degrees();
            for c in 0..4 {
                moved = moved.max((q[c] - by_paper[c]).abs());
            }
        }
        // The fixture's defects (up to 0.05 mm and deg) move the commands measurably.
        assert!(
            moved > 1e-4,
            "the defects changed the commands by {moved} deg"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A refused cold FKM answer exits 2 with the row named; a row that cannot be assembled
    /// stays an input error.
    #[test]
    fn a_refused_cold_fkm_answer_is_numerical_and_names_the_row() {
        let refused = ModelError::ColdFkmRefused {
            joints_deg: [1.0, 2.0, 3.0, 4.0],
            check: par4_model::ColdFkmCheck::AssemblyModeChanged {
                det: -1.0,
                home_det: 2.0,
            },
        };
        let error = fkm_row_error(&refused, "joints.csv:3");
        assert_eq!(error.kind, ExitKind::Numerical);
        let text = error.source.to_string();
        assert!(
            text.starts_with("joints.csv:3: the cold forward kinematics"),
            "{text}"
        );
        let unreachable = ModelError::ContinuationFailed {
            fraction: 0.5,
            cause: Box::new(ModelError::NotConverged {
                iterations: 8,
                residual: 1.0,
            }),
        };
        assert_eq!(
            fkm_row_error(&unreachable, "joints.csv:4").kind,
            ExitKind::Input
        );
    }

    fn table_of(poses: &[Pose]) -> NumericColumns<4> {
        NumericColumns {
            source: "poses.csv".into(),
            lines: (2..).take(poses.len()).collect(),
            rows: poses.iter().map(Pose::to_array).collect(),
        }
    }

    #[test]
    fn the_round_trip_of_exact_commands_passes() {
        let model = Geometry::par4_nominal().parallelogram_kinematics();
        let poses = [
            Pose::from_degrees(0.0, -50.0, -400.0, 0.0),
            Pose::from_degrees(100.0, -20.0, -400.0, 15.0),
            // Given as 350 deg, found near -10 deg: the same plate orientation.
            Pose::from_degrees(-50.0, 20.0, -420.0, 350.0),
        ];
        let table = table_of(&poses);
        let joints = ikm_rows(&model, &table, &poses).unwrap();
        let trip = round_trip(&model, &table, &poses, &joints).unwrap();
        assert_eq!(trip.count, 3);
        assert!(trip.worst <= ROUND_TRIP_TOLERANCE_MM, "{trip:?}");
        assert!(trip.check().is_ok());
        assert!(
            trip.summary()
                .starts_with("round trip: max position error ")
        );
        assert!(
            trip.summary().ends_with(" deg over 3 poses"),
            "{}",
            trip.summary()
        );
    }

    #[test]
    fn a_round_trip_beyond_tolerance_is_a_numerical_failure_naming_the_row() {
        let model = Geometry::par4_nominal().parallelogram_kinematics();
        let poses = [
            Pose::from_degrees(0.0, -50.0, -400.0, 0.0),
            Pose::from_degrees(100.0, -20.0, -400.0, 15.0),
        ];
        let table = table_of(&poses);
        let mut joints = ikm_rows(&model, &table, &poses).unwrap();
        // Commands that do not belong to their pose, as a broken IKM would give.
        joints[1].0[2] += 1e-6;
        let trip = round_trip(&model, &table, &poses, &joints).unwrap();
        assert!(trip.worst > ROUND_TRIP_TOLERANCE_MM, "{trip:?}");
        assert_eq!(trip.worst_at, "poses.csv:3");
        let e = trip.check().unwrap_err();
        assert_eq!(e.kind, ExitKind::Numerical);
        assert!(
            e.to_string().starts_with("poses.csv:3: round trip error "),
            "{e}"
        );
    }

    #[test]
    fn a_nan_round_trip_error_fails() {
        let trip = RoundTrip {
            position_mm: f64::NAN,
            theta_deg: 0.0,
            worst: f64::NAN,
            worst_at: "poses.csv:2".into(),
            count: 1,
        };
        assert_eq!(trip.check().unwrap_err().kind, ExitKind::Numerical);
    }

    #[test]
    fn an_unreachable_pose_names_its_line() {
        let model = Geometry::par4_nominal().parallelogram_kinematics();
        let poses = [
            Pose::from_degrees(0.0, -50.0, -400.0, 0.0),
            Pose::from_degrees(0.0, -50.0, -2000.0, 0.0),
        ];
        let e = ikm_rows(&model, &table_of(&poses), &poses).unwrap_err();
        assert_eq!(e.kind, ExitKind::Input);
        assert!(
            e.to_string()
                .starts_with("poses.csv:3: pose unreachable by chain "),
            "{e}"
        );
    }
}
