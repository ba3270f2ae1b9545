//! No geometry file can make the TOML geometry reader panic (issue 5): mutations of
//! `fixtures/par4_nominal.toml` and random bytes through `Geometry::from_toml_str`, and, for a
//! smaller share, raw bytes through `Geometry::load` on a real file, whose errors must name it.

use crate::mutate::{Input, Verdict, fuzz, mutated, no_panic, random_input};
use par4_model::{
    Geometry, ModelError, PARALLELOGRAM_PARAMETER_NAMES, PARAMETER_COUNT, PARAMETER_NAMES,
};
use proptest::prelude::*;

const NOMINAL: &str = include_str!("../../../../fixtures/par4_nominal.toml");
const TILTED: &str = include_str!("../../../../fixtures/reference/tilt/tilted.toml");
const PARALLELOGRAM: &str = include_str!("../../../../fixtures/parallelogram/defects.toml");

/// What an accepted geometry must satisfy: what `validate` promises, checked independently.
fn check_accepted(g: &Geometry) -> Result<Verdict, TestCaseError> {
    let k = g.to_vector();
    prop_assert_eq!(k.len(), PARAMETER_COUNT);
    for (value, name) in k.iter().zip(PARAMETER_NAMES) {
        prop_assert!(value.is_finite(), "{} = {} accepted", name, value);
        let length = name == "h" || name.starts_with("arm") || name.starts_with("forearm");
        prop_assert!(
            !length || *value > 0.0,
            "length {} = {} accepted",
            name,
            value
        );
    }
    for (chain, c) in g.chains.iter().enumerate() {
        prop_assert!(c.tilt.is_finite(), "tilt{} = {} accepted", chain, c.tilt);
    }
    if let Some(p) = &g.parallelogram {
        for (value, name) in p.defect_vector().iter().zip(PARALLELOGRAM_PARAMETER_NAMES) {
            prop_assert!(value.is_finite(), "{} = {} accepted", name, value);
        }
        for (chain, c) in p.chains.iter().enumerate() {
            prop_assert!(
                c.bar_spacing.is_finite() && c.bar_spacing > 0.0,
                "bar_spacing{} = {} accepted",
                chain,
                c.bar_spacing
            );
            prop_assert!(
                c.plate_joint.iter().all(|v| v.is_finite()),
                "plate_joint{} = {:?} accepted",
                chain,
                c.plate_joint
            );
        }
        prop_assert!(
            p.reflector.iter().all(|v| v.is_finite()),
            "reflector = {:?} accepted",
            p.reflector
        );
    }
    Ok(Verdict::Accepted)
}

fn check_outcome(
    outcome: Result<Geometry, ModelError>,
    needle: &str,
) -> Result<Verdict, TestCaseError> {
    match outcome {
        Ok(g) => check_accepted(&g),
        Err(e) => {
            let message = e.to_string();
            prop_assert!(!message.trim().is_empty(), "empty message");
            prop_assert!(
                message.contains(needle),
                "{:?} does not name {}",
                message,
                needle
            );
            Ok(Verdict::Rejected)
        }
    }
}

fn parse(input: &Input) -> Result<Verdict, TestCaseError> {
    let text = input.text();
    let outcome = no_panic("Geometry::from_toml_str", input, || {
        Geometry::from_toml_str(&text)
    })?;
    check_outcome(outcome, "")
}

#[test]
fn mutated_geometry_files_never_panic() {
    fuzz(16_000, mutated(NOMINAL.as_bytes().to_vec()), parse).assert_both("mutated geometry");
}

#[test]
fn random_bytes_never_panic_the_geometry_reader() {
    // Random text is almost never a complete geometry: only the refusals are exercised here.
    let tally = fuzz(4_000, random_input(), parse);
    assert!(tally.rejected > 0);
}

#[test]
fn geometry_files_fail_with_their_name() {
    // Raw bytes, invalid UTF-8 included, through the file reader. par4-model has no tempfile
    // dev-dependency: one file per process, removed at the end.
    let dir = std::env::temp_dir().join(format!("par4-fuzz-geometry-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("geometry.toml");
    let name = path.display().to_string();
    let tally = fuzz(600, mutated(NOMINAL.as_bytes().to_vec()), |input| {
        std::fs::write(&path, &input.0).unwrap();
        let outcome = no_panic("Geometry::load", input, || Geometry::load(&path))?;
        check_outcome(outcome, &name)
    });
    let _ = std::fs::remove_dir_all(&dir);
    tally.assert_both("geometry files");
}

#[test]
fn the_unmutated_fixture_is_accepted() {
    // Otherwise every mutated case would stop at the same early error and fuzz nothing deep.
    let g = Geometry::from_toml_str(NOMINAL).unwrap();
    assert_eq!(g, Geometry::par4_nominal());
}

#[test]
fn mutated_tilted_geometry_files_never_panic() {
    // The optional `tilt` key of every chain, mutated as well.
    assert!(Geometry::from_toml_str(TILTED).unwrap().is_tilted());
    fuzz(4_000, mutated(TILTED.as_bytes().to_vec()), parse).assert_both("mutated tilted geometry");
}

#[test]
fn mutated_parallelogram_sections_never_panic() {
    // The optional `[parallelogram]` section, its arrays and its chain tables, mutated as well.
    assert!(
        Geometry::from_toml_str(PARALLELOGRAM)
            .unwrap()
            .parallelogram
            .is_some()
    );
    fuzz(4_000, mutated(PARALLELOGRAM.as_bytes().to_vec()), parse)
        .assert_both("mutated parallelogram geometry");
}
