//! One campaign of the model-selection study of docs/extended-model.md looked at closely:
//! what each candidate's fit gave, the tests and the choice, and the rows that the cold FKM
//! (the continuation from the home pose) of each identified geometry cannot assemble, or
//! assembles elsewhere, although the identification followed them.
//!
//! `cargo run --release -p par4-sim --example extended_run -- TILT PAIRS SEED RUN...`
//! (TILT in deg, as `[truth] tilt_deg`; PAIRS `consecutive` or `all`; the study example
//! `extended_model` uses seed 1, the tests of `tests/it/extended.rs` seeds 7 and 11).

use par4_identify::{
    IdentifyOptions, ModelKind, ModelSelectionOptions, ParameterSelection, select_model,
};
use par4_sim::{
    PAPER_TRACKER_SIGMA_MM, PairMode, RandomErrors, SimulationConfig, Stream, TrueGeometry,
    draw_true_geometry, max_parameter_errors, parameter_errors, run_seed, simulate_campaign,
    stream_rng,
};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        eprintln!("usage: extended_run TILT_DEG consecutive|all SEED RUN...");
        std::process::exit(1);
    }
    let tilt: f64 = args[0].parse().expect("TILT_DEG is a number");
    let pairs = if args[1] == "all" {
        PairMode::All
    } else {
        PairMode::Consecutive
    };
    let mut config = SimulationConfig::default();
    config.scenario.true_geometry = TrueGeometry::Random(RandomErrors {
        tilt_deg: tilt,
        ..RandomErrors::default()
    });
    config.scenario.plan.points = 120;
    config.scenario.plan.pairs = pairs;
    config.seed = args[2].parse().expect("SEED is an integer");
    let options = ModelSelectionOptions {
        noise_mm: Some(PAPER_TRACKER_SIGMA_MM),
        ..ModelSelectionOptions::default()
    };
    let scenario = &config.scenario;
    for run in args[3..]
        .iter()
        .map(|a| a.parse::<usize>().expect("RUN is an integer"))
    {
        let seed = run_seed(config.seed, run);
        let truth = draw_true_geometry(
            &scenario.nominal,
            &scenario.true_geometry,
            &mut stream_rng(seed, Stream::TrueGeometry),
        )
        .expect("a true geometry");
        let campaign = simulate_campaign(scenario, &truth, seed).expect("a campaign");
        let measured =
            par4_identify::Campaign::new(campaign.joints.clone(), campaign.measured.clone())
                .expect("a campaign");
        println!(
            "run {run}: true tilts {:+.4} {:+.4} deg",
            truth.chains[0].tilt.to_degrees(),
            truth.chains[1].tilt.to_degrees()
        );
        // Each candidate fitted alone, as the selection fits it (every shot kept).
        for (name, selection) in [
            ("paper", ParameterSelection::paper_default()),
            ("extended", ParameterSelection::extended_default()),
        ] {
            let fit_options = IdentifyOptions {
                selection,
                outliers: par4_identify::OutlierOptions {
                    handling: par4_identify::OutlierHandling::Keep,
                    ..Default::default()
                },
                ..config.identify.clone()
            };
            match par4_identify::identify(
                &scenario.nominal,
                &measured,
                &campaign.pairs,
                &fit_options,
            ) {
                Err(e) => println!("  {name} fit: error: {e}"),
                Ok(found) => {
                    let found = found.identification;
                    let errors = parameter_errors(&found, &truth);
                    let (mm, deg) = max_parameter_errors(
                        &errors
                            .iter()
                            .filter(|e| !e.name.starts_with("tilt"))
                            .cloned()
                            .collect::<Vec<_>>(),
                    );
                    println!(
                        "  {name} fit: rms {:.5} mm, max {:.5} mm, {}, largest errors of the paper's parameters {mm:.4} mm {deg:.5} deg, point noise {:.6} mm",
                        found.after.rms_mm,
                        found.after.max_mm,
                        found.report.termination,
                        found.uncertainty.point_noise_mm.unwrap_or(f64::NAN),
                    );
                    for (e, std) in errors.iter().zip(&found.uncertainty.std) {
                        if e.name.starts_with("tilt") {
                            println!(
                                "    {}: identified {:+.5} deg, error {:+.5} deg, std {:.5} deg",
                                e.name,
                                e.identified_error,
                                e.error,
                                std.to_degrees()
                            );
                        }
                    }
                    let model = found.geometry.kinematics();
                    for (k, q) in measured.joints().iter().enumerate() {
                        let p = found.poses[k];
                        match model.fkm_cold(q) {
                            Err(e) => println!(
                                "    row {}: the cold FKM of the identified geometry fails ({e}); the identification followed it to ({:.2}, {:.2}, {:.2}) mm",
                                k + 1,
                                p.x,
                                p.y,
                                p.z
                            ),
                            Ok(c) => {
                                let gap = ((c.x - p.x).powi(2)
                                    + (c.y - p.y).powi(2)
                                    + (c.z - p.z).powi(2))
                                .sqrt();
                                if gap > 1e-6 {
                                    println!(
                                        "    row {}: the cold FKM of the identified geometry reaches ({:.2}, {:.2}, {:.2}) mm, theta {:.2} deg, {gap:.2} mm from where the identification followed it, ({:.2}, {:.2}, {:.2}) mm, theta {:.2} deg",
                                        k + 1,
                                        c.x,
                                        c.y,
                                        c.z,
                                        c.theta.to_degrees(),
                                        p.x,
                                        p.y,
                                        p.z,
                                        p.theta.to_degrees()
                                    );
                                }
                            }
                        }
                    }
                    let followed = par4_identify::predict_distances_from(
                        &scenario.nominal,
                        &found.geometry,
                        &measured,
                    );
                    println!(
                        "    every distance predicted by the identified geometry: rows not assembled by its cold FKM {}, by following each row from the nominal {}",
                        par4_identify::predict_distances(&found.geometry, &measured)
                            .rows_not_assembled,
                        followed.rows_not_assembled
                    );
                }
            }
        }
        match select_model(
            &scenario.nominal,
            &measured,
            &campaign.pairs,
            &config.identify,
            &options,
            None,
        ) {
            Err(e) => println!("  auto: error: {e}"),
            Ok(selection) => {
                let cv = |kind| {
                    selection
                        .candidate(kind)
                        .map_or(f64::NAN, |c| c.cross_validation.prediction.stats.rms_mm)
                };
                let extended = selection.candidate(ModelKind::Extended);
                println!(
                    "  auto: {} ({:?}); F p {:.3e}, Wald W {:.3} p {:.3e}; cross-validated rms paper {:.4} mm, extended {:.4} mm",
                    selection.chosen.name(),
                    selection.reason,
                    extended.and_then(|c| c.p_value).unwrap_or(f64::NAN),
                    extended.and_then(|c| c.wald_statistic).unwrap_or(f64::NAN),
                    extended.and_then(|c| c.wald_p_value).unwrap_or(f64::NAN),
                    cv(ModelKind::Paper),
                    cv(ModelKind::Extended),
                );
                for failure in &selection.failed {
                    println!(
                        "  auto: the {} model's fit failed: {}",
                        failure.model.name(),
                        failure.error
                    );
                }
            }
        }
    }
}
