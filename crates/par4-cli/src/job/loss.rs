//! `loss` and `loss_scale_mm`: the robust loss of an identification, shared by identify and
//! study jobs.

use par4_identify::{DEFAULT_LOSS_SCALE_MM, Loss};
use serde::Deserialize;
use toml::Spanned;

use super::source::Source;

/// `loss = "squared" | "huber" | "soft_l1" | "cauchy"`.
#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "snake_case")]
pub(super) enum RawLoss {
    Squared,
    Huber,
    SoftL1,
    Cauchy,
}

/// The loss of `loss` and `loss_scale_mm` (both optional; the scale defaults to
/// [`DEFAULT_LOSS_SCALE_MM`] and is refused with `loss = "squared"`, which has none).
pub(super) fn loss_option(
    kind: Option<&Spanned<RawLoss>>,
    scale: Option<&Spanned<f64>>,
    source: &Source,
) -> anyhow::Result<Loss> {
    let value = match scale {
        None => DEFAULT_LOSS_SCALE_MM,
        Some(s) => {
            let value = *s.get_ref();
            if !(value.is_finite() && value > 0.0) {
                return Err(source.at(
                    s.span(),
                    format!("`loss_scale_mm` must be a finite number > 0, not {value}"),
                ));
            }
            value
        }
    };
    Ok(match kind.map(|k| *k.get_ref()) {
        None | Some(RawLoss::Squared) => {
            if let Some(s) = scale {
                return Err(source.at(
                    s.span(),
                    "`loss_scale_mm` needs a robust `loss` (\"huber\", \"soft_l1\" or \"cauchy\")",
                ));
            }
            Loss::Squared
        }
        Some(RawLoss::Huber) => Loss::Huber { scale: value },
        Some(RawLoss::SoftL1) => Loss::SoftL1 { scale: value },
        Some(RawLoss::Cauchy) => Loss::Cauchy { scale: value },
    })
}
