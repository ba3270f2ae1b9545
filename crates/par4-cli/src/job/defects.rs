//! The defects of the forearm parallelograms in an identify job's `parameters`: their names
//! (`rod_difference0` .. `plate_bar_vertical3`) and the shorthand `defects` for all 24 are
//! taken out of the list before the parameters of K are read, and identified next to them
//! (they need the nominal's `[parallelogram]` section; `docs/jobs.md`).

use identify::DEFECTS_SHORTHAND;
use par4_identify as identify;
use par4_model::{PARALLELOGRAM_PARAMETER_NAMES, parallelogram_parameter_index};
use toml::Spanned;

use super::source::Source;

/// A list of names as the job file gives them, each with its place in the file.
type NameList = Spanned<Vec<Spanned<String>>>;

/// `list` without its defect entries, and the defects it names in vector order (all 24 for
/// the shorthand); a defect named twice, or alone and through the shorthand, is refused at its
/// line.
pub(super) fn split_defects(
    list: NameList,
    source: &Source,
) -> anyhow::Result<(NameList, Vec<&'static str>)> {
    let span = list.span();
    let mut rest = Vec::new();
    let mut chosen = [false; PARALLELOGRAM_PARAMETER_NAMES.len()];
    for name in list.into_inner() {
        let indices: Vec<usize> = if name.get_ref() == DEFECTS_SHORTHAND {
            (0..PARALLELOGRAM_PARAMETER_NAMES.len()).collect()
        } else if let Some(index) = parallelogram_parameter_index(name.get_ref()) {
            vec![index]
        } else {
            rest.push(name);
            continue;
        };
        for index in indices {
            if chosen[index] {
                return Err(source.at(
                    name.span(),
                    format!(
                        "`{}` selects `{}`, which is already in `parameters`",
                        name.get_ref(),
                        PARALLELOGRAM_PARAMETER_NAMES[index]
                    ),
                ));
            }
            chosen[index] = true;
        }
    }
    let defects = PARALLELOGRAM_PARAMETER_NAMES
        .iter()
        .zip(chosen)
        .filter_map(|(n, c)| c.then_some(*n))
        .collect();
    Ok((Spanned::new(span, rest), defects))
}
