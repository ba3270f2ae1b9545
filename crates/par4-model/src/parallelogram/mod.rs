//! Non-perfect forearm parallelograms (relaxing the paper's hypotheses i and iv): the defects of
//! each forearm parallelogram, the lever arms that turn the plate rotation they cause into a
//! displacement of the measured point, their names and vector order, validation, and the
//! `[parallelogram]` section of the geometry files. The kinematics built on them is in
//! [`kinematics`]; the derivation is in `docs/model.md` ("Extension: non-perfect
//! parallelograms").

pub(crate) mod kinematics;

use std::fmt::Write as _;

use serde::Deserialize;

use crate::{ModelError, ParameterKind};

/// Number of defect parameters per chain: `rod_difference, spacing_difference,
/// arm_bar_radial, arm_bar_tangential, plate_bar_radial, plate_bar_vertical`.
pub const DEFECTS_PER_CHAIN: usize = 6;

/// Number of entries of the defect vector: six per chain, chain-major.
pub const PARALLELOGRAM_PARAMETER_COUNT: usize = 4 * DEFECTS_PER_CHAIN;

/// Keys of one `[[parallelogram.chain]]` table that are defects, in vector order.
pub const DEFECT_KEYS: [&str; DEFECTS_PER_CHAIN] = [
    "rod_difference",
    "spacing_difference",
    "arm_bar_radial",
    "arm_bar_tangential",
    "plate_bar_radial",
    "plate_bar_vertical",
];

/// Names of the defect vector: [`DEFECT_KEYS`] followed by the chain index, chain-major
/// (`rod_difference0, spacing_difference0, ..., plate_bar_vertical3`).
pub const PARALLELOGRAM_PARAMETER_NAMES: [&str; PARALLELOGRAM_PARAMETER_COUNT] = [
    "rod_difference0",
    "spacing_difference0",
    "arm_bar_radial0",
    "arm_bar_tangential0",
    "plate_bar_radial0",
    "plate_bar_vertical0",
    "rod_difference1",
    "spacing_difference1",
    "arm_bar_radial1",
    "arm_bar_tangential1",
    "plate_bar_radial1",
    "plate_bar_vertical1",
    "rod_difference2",
    "spacing_difference2",
    "arm_bar_radial2",
    "arm_bar_tangential2",
    "plate_bar_radial2",
    "plate_bar_vertical2",
    "rod_difference3",
    "spacing_difference3",
    "arm_bar_radial3",
    "arm_bar_tangential3",
    "plate_bar_radial3",
    "plate_bar_vertical3",
];

/// The index in the defect vector of a name such as `rod_difference2`, or `None`.
pub fn parallelogram_parameter_index(name: &str) -> Option<usize> {
    PARALLELOGRAM_PARAMETER_NAMES
        .iter()
        .position(|n| *n == name)
}

/// The kind of entry `index` of the defect vector: the two differences are lengths, the four
/// bar-direction errors angles.
pub const fn parallelogram_parameter_kind(index: usize) -> ParameterKind {
    match index % DEFECTS_PER_CHAIN {
        0 | 1 => ParameterKind::Length,
        _ => ParameterKind::Angle,
    }
}

/// One forearm parallelogram as built: two rods of lengths L_i + dL_i/2 and L_i - dL_i/2
/// between an arm-side bar and a plate-side bar, in internal units (mm, rad).
///
/// The arm-side bar has spacing e_i (`bar_spacing`) and direction
/// a_i = v_i + `arm_bar_radial` r_i + `arm_bar_tangential` t_i, where r_i is the arm's direction
/// (A_i - P_i)/l_i and t_i = dA_i/dphi_i / l_i, both turning with the arm; the plate-side bar
/// has spacing e_i + de_i and direction b_i = v_i + `plate_bar_radial` u_i +
/// `plate_bar_vertical` z0 in the plate's frame. The rod of length L_i + dL_i/2 joins the ends
/// at +e_i/2 a_i and +(e_i + de_i)/2 b_i. All defects zero is a perfect parallelogram.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ChainParallelogram {
    /// Spacing e_i of the rods at the arm (mm): a drawing value, positive.
    pub bar_spacing: f64,
    /// dL_i: length of the rod at +e_i/2 a_i minus that of the rod at -e_i/2 a_i (mm).
    pub rod_difference: f64,
    /// de_i: spacing at the plate minus spacing at the arm (mm).
    pub spacing_difference: f64,
    /// Error of the arm-side bar direction along the arm (rad).
    pub arm_bar_radial: f64,
    /// Error of the arm-side bar direction along the arm tip's motion (rad).
    pub arm_bar_tangential: f64,
    /// Error of the plate-side bar direction along u_i (rad).
    pub plate_bar_radial: f64,
    /// Error of the plate-side bar direction along z0 (rad).
    pub plate_bar_vertical: f64,
    /// Offset of the centre of the plate-side bar from the model's plate point B'_i, in the
    /// plate's frame (mm): a drawing value. The contraction of the plate to a bar (the paper's
    /// Fig. 4) moves this offset into the motor position; it matters again once the plate turns.
    pub plate_joint: [f64; 3],
}

impl ChainParallelogram {
    /// The six defects, in the order of [`DEFECT_KEYS`] (mm, rad).
    pub fn defects(&self) -> [f64; DEFECTS_PER_CHAIN] {
        [
            self.rod_difference,
            self.spacing_difference,
            self.arm_bar_radial,
            self.arm_bar_tangential,
            self.plate_bar_radial,
            self.plate_bar_vertical,
        ]
    }

    fn set_defects(&mut self, d: [f64; DEFECTS_PER_CHAIN]) {
        [
            self.rod_difference,
            self.spacing_difference,
            self.arm_bar_radial,
            self.arm_bar_tangential,
            self.plate_bar_radial,
            self.plate_bar_vertical,
        ] = d;
    }
}

/// The forearm parallelograms of the four chains and the reflector's lever arm: the optional
/// `[parallelogram]` section of a geometry ([`crate::Geometry::parallelogram`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ParallelogramGeometry {
    /// The four parallelograms, in chain order.
    pub chains: [ChainParallelogram; 4],
    /// Offset of the reflector from B'_0, in the plate's frame (mm): a drawing value. Constant
    /// while the plate does not turn (then no distance sees it), it moves the measured point
    /// by omega x reflector when the plate turns by omega.
    pub reflector: [f64; 3],
}

impl ParallelogramGeometry {
    /// Perfect parallelograms of spacing `bar_spacing` (mm), with no lever arms.
    pub fn perfect(bar_spacing: f64) -> Self {
        Self {
            chains: [ChainParallelogram {
                bar_spacing,
                ..ChainParallelogram::default()
            }; 4],
            reflector: [0.0; 3],
        }
    }

    /// The defect vector in the order of [`PARALLELOGRAM_PARAMETER_NAMES`] (mm, rad).
    pub fn defect_vector(&self) -> [f64; PARALLELOGRAM_PARAMETER_COUNT] {
        let mut p = [0.0; PARALLELOGRAM_PARAMETER_COUNT];
        for (i, c) in self.chains.iter().enumerate() {
            p[i * DEFECTS_PER_CHAIN..(i + 1) * DEFECTS_PER_CHAIN].copy_from_slice(&c.defects());
        }
        p
    }

    /// These parallelograms with the defects of `p` (24 entries, mm and rad) and the same
    /// drawing values, validated.
    pub fn with_defect_vector(&self, p: &[f64]) -> Result<Self, ModelError> {
        if p.len() != PARALLELOGRAM_PARAMETER_COUNT {
            return Err(ModelError::VectorLength {
                expected: PARALLELOGRAM_PARAMETER_COUNT,
                found: p.len(),
            });
        }
        let mut out = *self;
        for (i, c) in out.chains.iter_mut().enumerate() {
            let mut d = [0.0; DEFECTS_PER_CHAIN];
            d.copy_from_slice(&p[i * DEFECTS_PER_CHAIN..(i + 1) * DEFECTS_PER_CHAIN]);
            c.set_defects(d);
        }
        out.validate()?;
        Ok(out)
    }

    /// Whether every parallelogram is perfect (every defect zero).
    pub fn is_perfect(&self) -> bool {
        self.defect_vector().iter().all(|d| *d == 0.0)
    }

    /// Checks that every value is finite and every spacing positive; errors name the value
    /// (`rod_difference2`, `bar_spacing0`, `plate_joint3`, `reflector`).
    pub fn validate(&self) -> Result<(), ModelError> {
        let invalid = |name: String, value: f64, reason| {
            Err(ModelError::InvalidParameter {
                name,
                value,
                reason,
            })
        };
        for (index, value) in self.defect_vector().into_iter().enumerate() {
            if !value.is_finite() {
                return invalid(
                    PARALLELOGRAM_PARAMETER_NAMES[index].to_owned(),
                    parallelogram_parameter_kind(index).to_file_units(value),
                    "not a finite number",
                );
            }
        }
        for (i, c) in self.chains.iter().enumerate() {
            if !c.bar_spacing.is_finite() {
                return invalid(
                    format!("bar_spacing{i}"),
                    c.bar_spacing,
                    "not a finite number",
                );
            }
            if c.bar_spacing <= 0.0 {
                return invalid(
                    format!("bar_spacing{i}"),
                    c.bar_spacing,
                    "a length must be positive",
                );
            }
            if let Some(v) = c.plate_joint.iter().find(|v| !v.is_finite()) {
                return invalid(format!("plate_joint{i}"), *v, "not a finite number");
            }
        }
        if let Some(v) = self.reflector.iter().find(|v| !v.is_finite()) {
            return invalid("reflector".to_owned(), *v, "not a finite number");
        }
        Ok(())
    }

    /// Appends the `[parallelogram]` section in the file schema (mm, deg).
    pub(crate) fn write_toml(&self, out: &mut String, float: fn(f64) -> String) {
        let triple = |v: [f64; 3]| format!("[{}, {}, {}]", float(v[0]), float(v[1]), float(v[2]));
        let _ = writeln!(out, "\n[parallelogram]");
        let _ = writeln!(out, "reflector = {}", triple(self.reflector));
        for c in &self.chains {
            let _ = writeln!(out, "\n[[parallelogram.chain]]");
            let _ = writeln!(out, "bar_spacing = {}", float(c.bar_spacing));
            let _ = writeln!(out, "plate_joint = {}", triple(c.plate_joint));
            for (k, (key, value)) in DEFECT_KEYS.iter().zip(c.defects()).enumerate() {
                let value = parallelogram_parameter_kind(k).to_file_units(value);
                let _ = writeln!(out, "{key} = {}", float(value));
            }
        }
    }
}

/// The `[parallelogram]` section as written in files (mm, deg).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawParallelogram {
    #[serde(default)]
    reflector: [f64; 3],
    chain: Vec<RawChainParallelogram>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChainParallelogram {
    bar_spacing: f64,
    #[serde(default)]
    plate_joint: [f64; 3],
    #[serde(default)]
    rod_difference: f64,
    #[serde(default)]
    spacing_difference: f64,
    #[serde(default)]
    arm_bar_radial: f64,
    #[serde(default)]
    arm_bar_tangential: f64,
    #[serde(default)]
    plate_bar_radial: f64,
    #[serde(default)]
    plate_bar_vertical: f64,
}

impl TryFrom<RawParallelogram> for ParallelogramGeometry {
    type Error = ModelError;

    fn try_from(raw: RawParallelogram) -> Result<Self, ModelError> {
        if raw.chain.len() != 4 {
            return Err(ModelError::ParallelogramChainCount {
                found: raw.chain.len(),
            });
        }
        let chains = std::array::from_fn(|i| {
            let c = &raw.chain[i];
            ChainParallelogram {
                bar_spacing: c.bar_spacing,
                rod_difference: c.rod_difference,
                spacing_difference: c.spacing_difference,
                arm_bar_radial: c.arm_bar_radial.to_radians(),
                arm_bar_tangential: c.arm_bar_tangential.to_radians(),
                plate_bar_radial: c.plate_bar_radial.to_radians(),
                plate_bar_vertical: c.plate_bar_vertical.to_radians(),
                plate_joint: c.plate_joint,
            }
        });
        let p = Self {
            chains,
            reflector: raw.reflector,
        };
        p.validate()?;
        Ok(p)
    }
}
