//! The model-selection study of docs/extended-model.md: simulated robots with tilted motor
//! axes (opposite chains alike, uniform in +-tilt), Table I-sized random errors, 120 boundary
//! points, tracker noise 0.015/sqrt(3) mm, identified with the paper's 22 parameters and with
//! the extended model (+ tilt02, tilt13), and `auto` choosing between them.
//!
//! `cargo run --release -p par4-sim --example extended_model -- RUNS PAIRS TILT...`
//! (defaults: 200 runs, `consecutive`, tilts 0 0.05 0.1 0.3 1.0 deg; PAIRS `consecutive` or
//! `all`). Prints one line per tilt; a run where one candidate's fit fails counts in that
//! candidate's "fit failed" list and its figures come from the other candidate alone.

use par4_identify::ModelSelectionOptions;
use par4_sim::{
    PAPER_TRACKER_SIGMA_MM, PairMode, RandomErrors, SimulationConfig, TrueGeometry,
    model_selection_run, percentile,
};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let runs: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(200);
    let pairs = match args.get(1).map(String::as_str) {
        Some("all") => PairMode::All,
        _ => PairMode::Consecutive,
    };
    let tilts: Vec<f64> = if args.len() > 2 {
        args[2..].iter().filter_map(|a| a.parse().ok()).collect()
    } else {
        vec![0.0, 0.05, 0.1, 0.3, 1.0]
    };
    let options = ModelSelectionOptions {
        noise_mm: Some(PAPER_TRACKER_SIGMA_MM),
        ..ModelSelectionOptions::default()
    };
    println!("{runs} runs per tilt, pairs {pairs:?}, 120 points, noise 0.015/sqrt(3) mm, seed 1");
    println!(
        "tilt_deg | auto chose extended | paper rms after (median, p95) | paper max after (median, p95) | \
         extended rms after (median, p95) | extended max after (median, p95) | cv rms paper / extended (median) | \
         tilt error rms (deg) | normalised tilt error rms | paper-parameter max errors extended (median mm, deg) | \
         selection time (median s) | failed runs | fit failed: paper / extended (runs) | Wald p < 0.01 / < 0.05 | mean Wald W (chi^2(2): 2) | held-out rows not assembled, paper / extended | extended chosen in runs"
    );
    for &tilt in &tilts {
        let mut config = SimulationConfig::default();
        config.scenario.true_geometry = TrueGeometry::Random(RandomErrors {
            tilt_deg: tilt,
            ..RandomErrors::default()
        });
        config.scenario.plan.pairs = pairs;
        config.seed = 1;
        let mut chose_extended = 0;
        let mut failed = 0;
        let (mut paper_rms, mut paper_max, mut ext_rms, mut ext_max) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut cv_paper, mut cv_ext, mut seconds) = (Vec::new(), Vec::new(), Vec::new());
        let (mut tilt_sq, mut z_sq, mut tilt_n) = (0.0, 0.0, 0usize);
        let (mut lin, mut ang) = (Vec::new(), Vec::new());
        let (mut wald_01, mut wald_05, mut wald_sum, mut wald_n) = (0, 0, 0.0, 0usize);
        let mut chosen_runs = Vec::new();
        let (mut paper_failed, mut extended_failed) = (Vec::new(), Vec::new());
        let (mut paper_not_assembled, mut extended_not_assembled) = (0, 0);
        for run in 0..runs {
            let r = match model_selection_run(&config, &options, run) {
                Ok(r) => r,
                Err(e) => {
                    let cause =
                        std::error::Error::source(&e).map_or(String::new(), |c| format!(": {c}"));
                    eprintln!("tilt {tilt} run {run}: {e}{cause}");
                    failed += 1;
                    continue;
                }
            };
            if r.chosen == "extended" {
                chose_extended += 1;
                chosen_runs.push(run);
            }
            if let (Some(w), Some(p)) = (r.wald_statistic, r.wald_p_value) {
                wald_sum += w;
                wald_n += 1;
                wald_01 += usize::from(p < 0.01);
                wald_05 += usize::from(p < 0.05);
            }
            for (model, error) in &r.failed {
                eprintln!("tilt {tilt} run {run}: the {model} model's fit failed: {error}");
                match *model {
                    "paper" => paper_failed.push(run),
                    _ => extended_failed.push(run),
                }
            }
            seconds.push(r.selection_seconds);
            if let Some(paper) = &r.paper {
                paper_rms.push(paper.after_mm.rms);
                paper_max.push(paper.after_mm.max);
                cv_paper.push(paper.cross_validated_rms_mm);
                paper_not_assembled += paper.cross_validation_rows_not_assembled;
            }
            let Some(extended) = &r.extended else {
                continue;
            };
            ext_rms.push(extended.after_mm.rms);
            ext_max.push(extended.after_mm.max);
            cv_ext.push(extended.cross_validated_rms_mm);
            extended_not_assembled += extended.cross_validation_rows_not_assembled;
            lin.push(extended.max_linear_error_mm);
            ang.push(extended.max_angular_error_deg);
            for k in 0..2 {
                tilt_sq += r.tilt_errors_deg[k].powi(2);
                z_sq += (r.tilt_errors_deg[k] / r.tilt_std_deg[k]).powi(2);
                tilt_n += 1;
            }
        }
        let done = runs - failed;
        let q = |v: &mut Vec<f64>, p: f64| percentile(v, p / 100.0);
        println!(
            "{tilt} | {chose_extended} of {done} | {:.4}, {:.4} | {:.4}, {:.4} | {:.4}, {:.4} | {:.4}, {:.4} | {:.4} / {:.4} | {:.5} | {:.3} | {:.4}, {:.5} | {:.2} | {failed} | {paper_failed:?} / {extended_failed:?} | {wald_01} / {wald_05} of {wald_n} | {:.3} | {paper_not_assembled} / {extended_not_assembled} | {}",
            q(&mut paper_rms, 50.0),
            q(&mut paper_rms, 95.0),
            q(&mut paper_max, 50.0),
            q(&mut paper_max, 95.0),
            q(&mut ext_rms, 50.0),
            q(&mut ext_rms, 95.0),
            q(&mut ext_max, 50.0),
            q(&mut ext_max, 95.0),
            q(&mut cv_paper, 50.0),
            q(&mut cv_ext, 50.0),
            (tilt_sq / tilt_n.max(1) as f64).sqrt(),
            (z_sq / tilt_n.max(1) as f64).sqrt(),
            q(&mut lin, 50.0),
            q(&mut ang, 50.0),
            q(&mut seconds, 50.0),
            wald_sum / wald_n.max(1) as f64,
            if chose_extended * 2 < done {
                format!("{chosen_runs:?}")
            } else {
                "(most)".to_owned()
            },
        );
    }
}
