//! The model selection when a candidate's fit fails: the failure is evidence against that
//! model, so `select_model` chooses the other and lists the failure with its error; when every
//! candidate fails, the error names each failure; an error of the input is returned as it is.
//!
//! A fit is made to fail here honestly through the library's own refusal: a selection of all
//! 29 parameters cannot be identified from distances (the base's three translations and its
//! rotation about z0 are invisible), which the identification refuses as rank-deficient, a
//! numerical failure. par4-sim's `tests/it/extended.rs` has the other case, a campaign on
//! which the paper's model itself fails.

use std::path::PathBuf;

use par4_identify::{
    Campaign, CsvFormat, IdentifyError, IdentifyOptions, ModelKind, ModelSelectionOptions,
    PairSelection, ParameterSelection, read_measurements, select_model,
};
use par4_model::{Geometry, PARAMETER_NAMES};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures")
}

fn tilt_campaign() -> (Geometry, Campaign) {
    let nominal = Geometry::load(fixtures().join("par4_nominal.toml")).unwrap();
    let data = read_measurements(
        &fixtures().join("reference/tilt/campaign/points.csv"),
        &CsvFormat::default(),
    )
    .unwrap();
    (nominal, Campaign::from_measurements(&data).unwrap())
}

/// All 29 parameters of the paper's model: rank-deficient from distances.
fn every_paper_parameter() -> ParameterSelection {
    ParameterSelection::from_names(&PARAMETER_NAMES).unwrap()
}

fn options() -> ModelSelectionOptions {
    ModelSelectionOptions {
        noise_mm: Some(0.015 / 3f64.sqrt()),
        ..ModelSelectionOptions::default()
    }
}

#[test]
fn a_candidate_whose_fit_fails_is_listed_and_the_other_is_chosen() {
    let (nominal, campaign) = tilt_campaign();
    let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
    let failing_paper = IdentifyOptions {
        selection: every_paper_parameter(),
        ..IdentifyOptions::default()
    };
    let selection = select_model(
        &nominal,
        &campaign,
        &pairs,
        &failing_paper,
        &options(),
        None,
    )
    .expect("the extended candidate is fitted");
    println!("{}", selection.reason);
    assert_eq!(selection.chosen, ModelKind::Extended);
    assert_eq!(selection.candidates.len(), 1);
    assert_eq!(selection.failed.len(), 1);
    let failure = selection
        .failure(ModelKind::Paper)
        .expect("the paper's failure");
    assert_eq!(failure.parameters, 29);
    assert!(
        matches!(
            *failure.error,
            IdentifyError::RankDeficient { parameters: 29, .. }
        ),
        "{:?}",
        failure.error
    );
    assert!(selection.candidate(ModelKind::Paper).is_none());
    // The reason says which fit failed, and why, in the error's own words.
    assert!(
        selection
            .reason
            .contains("the paper model could not be fitted")
            && selection.reason.contains(&failure.error.to_string())
            && selection.reason.contains("the extended model"),
        "{}",
        selection.reason
    );
    let chosen = selection.chosen_candidate();
    assert_eq!(chosen.model, ModelKind::Extended);
    assert!(chosen.chosen);
    // The extended fit is the ordinary one: at the noise of a distance on this campaign.
    assert!(chosen.identified.identification.after.rms_mm < 0.02);
    assert!(chosen.cross_validation.prediction.distances > 0);
    // No comparison was made, so no test statistic is claimed.
    assert!(chosen.wald_statistic.is_none() && chosen.f_statistic.is_none());
    assert_eq!(
        selection.into_chosen().identification.selection.len(),
        ParameterSelection::extended_default().len()
    );
}

#[test]
fn when_every_candidate_fails_the_error_names_each_failure() {
    let (nominal, campaign) = tilt_campaign();
    let pairs = PairSelection::Consecutive.pairs(campaign.len()).unwrap();
    let failing_paper = IdentifyOptions {
        selection: every_paper_parameter(),
        ..IdentifyOptions::default()
    };
    let mut names: Vec<&str> = PARAMETER_NAMES.to_vec();
    names.extend(["tilt02", "tilt13"]);
    let failing_extended = ModelSelectionOptions {
        extended: ParameterSelection::from_names(&names).unwrap(),
        ..options()
    };
    let error = select_model(
        &nominal,
        &campaign,
        &pairs,
        &failing_paper,
        &failing_extended,
        None,
    )
    .unwrap_err();
    let message = error.to_string();
    println!("{message}");
    assert!(error.is_numerical());
    let IdentifyError::NoCandidateFitted {
        paper_parameters,
        paper,
        extended_parameters,
        extended,
    } = &error
    else {
        panic!("{error:?}")
    };
    assert_eq!((*paper_parameters, *extended_parameters), (29, 31));
    assert!(matches!(**paper, IdentifyError::RankDeficient { .. }));
    assert!(matches!(**extended, IdentifyError::RankDeficient { .. }));
    assert!(
        message.contains("the paper's model (29 parameters): rank-deficient")
            && message.contains("the extended model (31 parameters): rank-deficient"),
        "{message}"
    );
}

#[test]
fn an_input_error_is_returned_as_it_is() {
    let (nominal, campaign) = tilt_campaign();
    // Four rows give two consecutive distances: too few for any candidate, the user's to fix.
    let few = Campaign::new(
        campaign.joints()[..4].to_vec(),
        campaign.points()[..4].to_vec(),
    )
    .unwrap();
    let pairs = PairSelection::Consecutive.pairs(few.len()).unwrap();
    let error = select_model(
        &nominal,
        &few,
        &pairs,
        &IdentifyOptions::default(),
        &options(),
        None,
    )
    .unwrap_err();
    assert!(!error.is_numerical(), "{error:?}");
    assert!(
        matches!(error, IdentifyError::TooFewResiduals { residuals: 2, .. }),
        "{error:?}"
    );
}
