//! Repeated shots of one target: their robust location and the shots far from their siblings,
//! in the measurement table and the tracker export.

use std::path::PathBuf;

use par4_identify::{
    CsvFormat, JointLogFormat, REPEAT_OUTLIER_THRESHOLD, TrackerExportFormat, join_by_name,
    parse_joint_log, parse_measurements, parse_tracker_export, read_joint_log, read_tracker_export,
};

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures")
        .join(rel)
}

fn combined() -> CsvFormat {
    CsvFormat {
        average_repeated_shots: true,
        ..CsvFormat::default()
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// Target A is shot three times, the second shot 1.2 mm off; the two good shots differ by
/// tracker-like noise. A is the only repeated target of the file.
const ONE_BLUNDER: &str = "id,q0,q1,q2,q3,x,y,z\n\
     A,10,20,30,40,-510.832,563.877,-2965.815\n\
     B,1,2,3,4,7,8,9\n\
     A,10,20,30,40,-510.832,565.077,-2965.815\n\
     C,5,6,7,8,1,2,3\n\
     A,10,20,30,40,-510.824,563.871,-2965.806\n";

#[test]
fn a_target_shot_three_times_with_one_blunder_is_located_by_its_two_good_shots() {
    let m = parse_measurements(ONE_BLUNDER, "rep.csv", &combined()).unwrap();
    assert_eq!(m.len(), 3);
    let a = &m.rows[0];
    assert_eq!((a.id.as_deref(), a.line, a.shots), (Some("A"), 2, 3));
    let good = [
        [-510.832, 563.877, -2965.815],
        [-510.824, 563.871, -2965.806],
    ];
    let mean = [0, 1, 2].map(|k| 0.5 * (good[0][k] + good[1][k]));
    assert!(distance(a.point, mean) < 1e-9, "{:?}", a.point);
    assert!((a.spread_mm - 0.5 * distance(good[0], good[1])).abs() < 1e-9);

    assert_eq!(m.repeat_outliers.len(), 1, "{:?}", m.repeat_outliers);
    let flagged = &m.repeat_outliers[0];
    assert_eq!(
        (
            flagged.row,
            flagged.id.as_str(),
            flagged.line,
            flagged.left_out
        ),
        (0, "A", 4, true)
    );
    let blunder = [-510.832, 565.077, -2965.815];
    assert!((flagged.distance_mm - distance(blunder, mean)).abs() < 1e-9);
    assert!(flagged.statistic > REPEAT_OUTLIER_THRESHOLD);
    assert!(m.repeat_scale_mm.unwrap() < 0.02, "{:?}", m.repeat_scale_mm);
}

#[test]
fn the_tracker_export_flags_a_blunder_among_the_shots_of_a_target() {
    let shots = parse_tracker_export(
        "c g A -510.832 563.877 -2965.815\n\
         c g B 7 8 9\n\
         c g A -510.832 565.077 -2965.815\n\
         c g A -510.824 563.871 -2965.806\n",
        "export.txt",
        &TrackerExportFormat::default(),
    )
    .unwrap();
    let log = parse_joint_log(
        "name,q0,q1,q2,q3\nB,1,2,3,4\nA,10,20,30,40\n",
        "log.csv",
        &JointLogFormat::default(),
    )
    .unwrap();
    let m = join_by_name(&shots, &log, "export.txt + log.csv").unwrap();
    let a = &m.rows[1];
    assert_eq!((a.id.as_deref(), a.shots), (Some("A"), 3));
    let mean = [-510.828, 563.874, -2965.8105];
    assert!(distance(a.point, mean) < 1e-9, "{:?}", a.point);
    assert_eq!(m.repeat_outliers.len(), 1, "{:?}", m.repeat_outliers);
    let flagged = &m.repeat_outliers[0];
    // The row of the joint log, the line of the export.
    assert_eq!((flagged.row, flagged.line, flagged.left_out), (1, 3, true));
    assert!((flagged.distance_mm - distance([-510.832, 565.077, -2965.815], mean)).abs() < 1e-9);
}

/// The SpatialAnalyzer fixture repeats five targets with micrometre offsets: nothing is far
/// from its siblings, and the two-shot targets keep the mean of their shots.
#[test]
fn the_repeats_of_the_tracker_fixture_are_all_sound() {
    let shots = read_tracker_export(
        &fixture("import/sa_export.txt"),
        &TrackerExportFormat::default(),
    )
    .unwrap();
    let log = read_joint_log(&fixture("import/sa_joints.csv"), &JointLogFormat::default()).unwrap();
    let m = join_by_name(&shots, &log, "sa").unwrap();
    assert!(m.repeat_outliers.is_empty(), "{:?}", m.repeat_outliers);
    let scale = m.repeat_scale_mm.unwrap();
    assert!((0.001..0.02).contains(&scale), "{scale}");
}

/// Without `average_repeated_shots` nothing is combined and nothing judged.
#[test]
fn rows_are_not_judged_when_repeats_are_not_combined() {
    let m = parse_measurements(ONE_BLUNDER, "rep.csv", &CsvFormat::default()).unwrap();
    assert_eq!(m.len(), 5);
    assert!(m.repeat_outliers.is_empty() && m.repeat_scale_mm.is_none());
}
