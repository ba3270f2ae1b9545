//! The geometric parameters: [`Geometry`] (the paper's 29-entry K of eq. 1, and the tilts of the
//! motor axes appended to it in the extended vector), their names, kinds and flat-vector order,
//! validation, and the TOML geometry files.

use std::fmt::Write as _;
use std::path::Path;

use serde::Deserialize;

use crate::ModelError;
use crate::parallelogram::{ParallelogramGeometry, RawParallelogram};

/// Number of geometric parameters in K (eq. 1).
pub const PARAMETER_COUNT: usize = 29;
/// Number of parameters per chain: `xp, yp, zp, alpha, q_offset, arm, forearm`.
pub const PARAMETERS_PER_CHAIN: usize = 7;

/// Names of the 29 parameters in the order of the flat vector: chain-major
/// (`xp0, yp0, zp0, alpha0, q_offset0, arm0, forearm0, xp1, ...`), then `h`.
pub const PARAMETER_NAMES: [&str; PARAMETER_COUNT] = [
    "xp0",
    "yp0",
    "zp0",
    "alpha0",
    "q_offset0",
    "arm0",
    "forearm0", //
    "xp1",
    "yp1",
    "zp1",
    "alpha1",
    "q_offset1",
    "arm1",
    "forearm1", //
    "xp2",
    "yp2",
    "zp2",
    "alpha2",
    "q_offset2",
    "arm2",
    "forearm2", //
    "xp3",
    "yp3",
    "zp3",
    "alpha3",
    "q_offset3",
    "arm3",
    "forearm3", //
    "h",
];

/// Number of parameters of the extended vector: the paper's 29, then the tilts of the four motor
/// axes, `tilt0..tilt3` at indices 29..=32 (an extension beyond the paper, which assumes every
/// motor axis horizontal: its hypothesis ii).
pub const EXTENDED_PARAMETER_COUNT: usize = PARAMETER_COUNT + 4;

/// Names of the extended vector: [`PARAMETER_NAMES`], then `tilt0..tilt3`.
pub const EXTENDED_PARAMETER_NAMES: [&str; EXTENDED_PARAMETER_COUNT] = {
    let mut names = [""; EXTENDED_PARAMETER_COUNT];
    let mut i = 0;
    while i < PARAMETER_COUNT {
        names[i] = PARAMETER_NAMES[i];
        i += 1;
    }
    names[PARAMETER_COUNT] = "tilt0";
    names[PARAMETER_COUNT + 1] = "tilt1";
    names[PARAMETER_COUNT + 2] = "tilt2";
    names[PARAMETER_COUNT + 3] = "tilt3";
    names
};

/// The index in the extended vector of the tilt of `chain` (29 + chain).
pub const fn tilt_index(chain: usize) -> usize {
    PARAMETER_COUNT + chain
}

/// Keys of one `[[chain]]` table, in vector order (the optional `tilt` is not among them: it is
/// not in the paper's K).
pub const CHAIN_KEYS: [&str; PARAMETERS_PER_CHAIN] =
    ["xp", "yp", "zp", "alpha", "q_offset", "arm", "forearm"];

/// Whether a parameter is a length (mm) or an angle (rad inside, deg in files).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParameterKind {
    /// A length, in mm.
    Length,
    /// An angle, in radians inside par4 and degrees in files and reports.
    Angle,
}

impl ParameterKind {
    /// The unit used in files and reports.
    pub const fn file_unit(self) -> &'static str {
        match self {
            Self::Length => "mm",
            Self::Angle => "deg",
        }
    }

    /// Converts an internal value (mm or rad) to file units (mm or deg).
    pub fn to_file_units(self, value: f64) -> f64 {
        match self {
            Self::Length => value,
            Self::Angle => value.to_degrees(),
        }
    }

    /// Converts a value in file units (mm or deg) to internal units (mm or rad).
    pub fn from_file_units(self, value: f64) -> f64 {
        match self {
            Self::Length => value,
            Self::Angle => value.to_radians(),
        }
    }
}

/// The kind of parameter `index` of the flat vector, or of the extended vector for indices
/// 29..=32 (the tilts, angles).
pub const fn parameter_kind(index: usize) -> ParameterKind {
    if index >= PARAMETER_COUNT {
        return ParameterKind::Angle;
    }
    match index % PARAMETERS_PER_CHAIN {
        3 | 4 if index < 28 => ParameterKind::Angle,
        _ => ParameterKind::Length,
    }
}

/// The index in the paper's flat vector K of a parameter name such as `forearm2`, or `None`;
/// `None` for the tilts too, which are not in K (see [`extended_parameter_index`]), so that
/// the index always fits a 29-entry vector.
pub fn parameter_index(name: &str) -> Option<usize> {
    PARAMETER_NAMES.iter().position(|n| *n == name)
}

/// The index in the extended vector of a parameter name, the tilts `tilt0..tilt3` (29..=32)
/// included, or `None`.
pub fn extended_parameter_index(name: &str) -> Option<usize> {
    EXTENDED_PARAMETER_NAMES.iter().position(|n| *n == name)
}

/// The geometry of one kinematic chain (motor, arm, forearm), in internal units (mm, rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainGeometry {
    /// x of the motor centre P_i in R0 (mm).
    pub xp: f64,
    /// y of the motor centre P_i in R0 (mm).
    pub yp: f64,
    /// z of the motor centre P_i in R0 (mm).
    pub zp: f64,
    /// Orientation of the motor frame about z0 (rad): u_i = (cos alpha_i, sin alpha_i, 0).
    pub alpha: f64,
    /// Joint offset (rad): the geometric arm angle is the joint reading plus this offset.
    pub q_offset: f64,
    /// Arm length l_i (mm).
    pub arm: f64,
    /// Forearm length L_i (mm).
    pub forearm: f64,
    /// Tilt beta_i of the motor axis (rad): the axis is turned by beta_i about u_i, out of the
    /// horizontal plane, so that the arm moves in the plane of u_i and
    /// w_i = cos(beta_i) z0 - sin(beta_i) v_i. Zero in the paper's model (its hypothesis ii);
    /// not in the paper's K, but entry 29 + i of the extended vector.
    pub tilt: f64,
}

impl ChainGeometry {
    fn to_array(self) -> [f64; PARAMETERS_PER_CHAIN] {
        [
            self.xp,
            self.yp,
            self.zp,
            self.alpha,
            self.q_offset,
            self.arm,
            self.forearm,
        ]
    }

    fn from_array(a: [f64; PARAMETERS_PER_CHAIN], tilt: f64) -> Self {
        Self {
            xp: a[0],
            yp: a[1],
            zp: a[2],
            alpha: a[3],
            q_offset: a[4],
            arm: a[5],
            forearm: a[6],
            tilt,
        }
    }
}

/// The 29 geometric parameters K of Par4 (eq. 1): four chains and the plate length `h`, and
/// the tilts of the motor axes (an extension, zero in the paper's model).
///
/// Internal units are mm and radians. Files (see [`Geometry::from_toml_str`]) use mm and degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// The four chains, in order 0..3.
    pub chains: [ChainGeometry; 4],
    /// Length h of the traveling-plate parallelogram (mm): B'2 = B'0 + h (-sin theta, cos theta, 0).
    pub h: f64,
    /// The non-perfect forearm parallelograms (an extension beyond the paper's hypotheses i and
    /// iv), or `None`: perfect parallelograms, the paper's model. Used only by
    /// [`crate::ParallelogramKinematics`]; [`crate::Kinematics`] is the model with perfect
    /// parallelograms whatever this holds. Not in K nor in the extended vector.
    pub parallelogram: Option<ParallelogramGeometry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGeometry {
    h: f64,
    chain: Vec<RawChain>,
    #[serde(default)]
    parallelogram: Option<RawParallelogram>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChain {
    xp: f64,
    yp: f64,
    zp: f64,
    alpha: f64,
    q_offset: f64,
    arm: f64,
    forearm: f64,
    #[serde(default)]
    tilt: f64,
}

impl Geometry {
    /// The nominal Par4 of the paper's Table I, with alpha_i = 45 + 90 i deg and no joint offset.
    pub fn par4_nominal() -> Self {
        const XP: [f64; 4] = [-172.5, 172.5, 172.5, -172.5];
        const YP: [f64; 4] = [-222.5, -222.5, 222.5, 222.5];
        let chains = std::array::from_fn(|i| ChainGeometry {
            xp: XP[i],
            yp: YP[i],
            zp: 0.0,
            alpha: (45.0 + 90.0 * i as f64).to_radians(),
            q_offset: 0.0,
            arm: 350.0,
            forearm: 350.0,
            tilt: 0.0,
        });
        Self {
            chains,
            h: 100.0,
            parallelogram: None,
        }
    }

    /// The flat vector K in the order of [`PARAMETER_NAMES`] (mm, rad): the paper's 29
    /// parameters, without the tilts (see [`Self::to_extended_vector`]).
    pub fn to_vector(&self) -> [f64; PARAMETER_COUNT] {
        let mut k = [0.0; PARAMETER_COUNT];
        for (i, chain) in self.chains.iter().enumerate() {
            k[i * PARAMETERS_PER_CHAIN..(i + 1) * PARAMETERS_PER_CHAIN]
                .copy_from_slice(&chain.to_array());
        }
        k[PARAMETER_COUNT - 1] = self.h;
        k
    }

    /// The geometry of a flat vector K in the order of [`PARAMETER_NAMES`] (mm, rad), validated,
    /// with every tilt zero (the paper's model). To change K while keeping the tilts of a
    /// geometry, go through [`Self::to_extended_vector`] and [`Self::from_extended_vector`].
    /// The result has no [`Self::parallelogram`] section (see [`Self::with_parallelogram`]).
    pub fn from_vector(k: &[f64]) -> Result<Self, ModelError> {
        if k.len() != PARAMETER_COUNT {
            return Err(ModelError::VectorLength {
                expected: PARAMETER_COUNT,
                found: k.len(),
            });
        }
        Self::from_parts(k, [0.0; 4])
    }

    /// The extended vector: K in the order of [`PARAMETER_NAMES`], then the tilts
    /// `tilt0..tilt3` (mm, rad), in the order of [`EXTENDED_PARAMETER_NAMES`].
    pub fn to_extended_vector(&self) -> [f64; EXTENDED_PARAMETER_COUNT] {
        let mut k = [0.0; EXTENDED_PARAMETER_COUNT];
        k[..PARAMETER_COUNT].copy_from_slice(&self.to_vector());
        for (i, chain) in self.chains.iter().enumerate() {
            k[tilt_index(i)] = chain.tilt;
        }
        k
    }

    /// The geometry of an extended vector (33 entries, see [`Self::to_extended_vector`]),
    /// validated, with no [`Self::parallelogram`] section (see [`Self::with_parallelogram`]).
    pub fn from_extended_vector(k: &[f64]) -> Result<Self, ModelError> {
        if k.len() != EXTENDED_PARAMETER_COUNT {
            return Err(ModelError::VectorLength {
                expected: EXTENDED_PARAMETER_COUNT,
                found: k.len(),
            });
        }
        Self::from_parts(
            &k[..PARAMETER_COUNT],
            std::array::from_fn(|i| k[tilt_index(i)]),
        )
    }

    fn from_parts(k: &[f64], tilts: [f64; 4]) -> Result<Self, ModelError> {
        let chains = std::array::from_fn(|i| {
            let mut a = [0.0; PARAMETERS_PER_CHAIN];
            a.copy_from_slice(&k[i * PARAMETERS_PER_CHAIN..(i + 1) * PARAMETERS_PER_CHAIN]);
            ChainGeometry::from_array(a, tilts[i])
        });
        let g = Self {
            chains,
            h: k[PARAMETER_COUNT - 1],
            parallelogram: None,
        };
        g.validate()?;
        Ok(g)
    }

    /// This geometry with the parallelograms `parallelogram` (`None`: perfect), validated.
    pub fn with_parallelogram(
        &self,
        parallelogram: Option<ParallelogramGeometry>,
    ) -> Result<Self, ModelError> {
        let g = Self {
            parallelogram,
            ..*self
        };
        g.validate()?;
        Ok(g)
    }

    /// The tilts of the four motor axes (rad).
    pub fn tilts(&self) -> [f64; 4] {
        self.chains.map(|c| c.tilt)
    }

    /// Whether some motor axis is tilted (the extension is in use).
    pub fn is_tilted(&self) -> bool {
        self.chains.iter().any(|c| c.tilt != 0.0)
    }

    /// Parameter `index` of the extended vector (mm or rad): of K for 0..=28, a tilt for
    /// 29..=32.
    ///
    /// # Panics
    /// If `index` is 33 or more (a programmer error).
    pub fn parameter(&self, index: usize) -> f64 {
        self.to_extended_vector()[index]
    }

    /// Checks that every value is finite and every length positive. Errors name the parameter.
    pub fn validate(&self) -> Result<(), ModelError> {
        for (index, value) in self.to_extended_vector().into_iter().enumerate() {
            let name = EXTENDED_PARAMETER_NAMES[index];
            let kind = parameter_kind(index);
            if !value.is_finite() {
                return Err(ModelError::InvalidParameter {
                    name: name.to_owned(),
                    value: kind.to_file_units(value),
                    reason: "not a finite number",
                });
            }
            let is_strict_length =
                name == "h" || name.starts_with("arm") || name.starts_with("forearm");
            if is_strict_length && value <= 0.0 {
                return Err(ModelError::InvalidParameter {
                    name: name.to_owned(),
                    value,
                    reason: "a length must be positive",
                });
            }
        }
        match &self.parallelogram {
            Some(p) => p.validate(),
            None => Ok(()),
        }
    }

    /// Parses the geometry schema: top-level `h`, then four `[[chain]]` tables with
    /// `xp, yp, zp, alpha, q_offset, arm, forearm` and the optional `tilt` (absent: 0), and the
    /// optional `[parallelogram]` section (absent: perfect parallelograms; see
    /// `docs/model.md`), lengths in mm and angles in degrees. Unknown keys are refused.
    pub fn from_toml_str(text: &str) -> Result<Self, ModelError> {
        let raw: RawGeometry = toml::from_str(text).map_err(|e| ModelError::Toml(e.to_string()))?;
        if raw.chain.len() != 4 {
            return Err(ModelError::ChainCount {
                found: raw.chain.len(),
            });
        }
        let chains = std::array::from_fn(|i| {
            let c = &raw.chain[i];
            ChainGeometry {
                xp: c.xp,
                yp: c.yp,
                zp: c.zp,
                alpha: c.alpha.to_radians(),
                q_offset: c.q_offset.to_radians(),
                arm: c.arm,
                forearm: c.forearm,
                tilt: c.tilt.to_radians(),
            }
        });
        let parallelogram = raw
            .parallelogram
            .map(ParallelogramGeometry::try_from)
            .transpose()?;
        let g = Self {
            chains,
            h: raw.h,
            parallelogram,
        };
        g.validate()?;
        Ok(g)
    }

    /// Reads a geometry file. Errors name the file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ModelError::Toml(message) => ModelError::Toml(format!("{}: {message}", path.display())),
            other => ModelError::Io {
                path: path.display().to_string(),
                message: other.to_string(),
            },
        })
    }

    /// The geometry in the file schema, with an optional comment header.
    ///
    /// Values are written with the shortest representation that reads back to the same
    /// double in file units, so a save/load round trip loses only the deg/rad conversion.
    /// `tilt` is written in every chain when some tilt is nonzero, and nowhere otherwise, and
    /// the `[parallelogram]` section only when there is one, so that a geometry of the paper's
    /// model is written exactly as before the extensions.
    pub fn to_toml_string(&self, header: &str) -> String {
        let mut out = String::new();
        for line in header.lines() {
            let _ = writeln!(out, "# {line}");
        }
        let _ = writeln!(out, "# lengths in mm, angles in degrees");
        let _ = writeln!(out, "h = {}", toml_float(self.h));
        for chain in &self.chains {
            let _ = writeln!(out, "\n[[chain]]");
            for (key, (index, value)) in CHAIN_KEYS
                .iter()
                .zip(chain.to_array().into_iter().enumerate())
            {
                let value = parameter_kind(index).to_file_units(value);
                let _ = writeln!(out, "{key} = {}", toml_float(value));
            }
            if self.is_tilted() {
                let _ = writeln!(out, "tilt = {}", toml_float(chain.tilt.to_degrees()));
            }
        }
        if let Some(p) = &self.parallelogram {
            p.write_toml(&mut out, toml_float);
        }
        out
    }

    /// Writes the geometry to `path` in the file schema.
    pub fn save(&self, path: impl AsRef<Path>, header: &str) -> Result<(), ModelError> {
        let path = path.as_ref();
        std::fs::write(path, self.to_toml_string(header)).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

/// A float that TOML reads back as a float (never as an integer).
fn toml_float(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_kinds_and_vector_agree() {
        assert_eq!(parameter_index("forearm3"), Some(27));
        assert_eq!(parameter_index("h"), Some(28));
        assert_eq!(parameter_kind(3), ParameterKind::Angle);
        assert_eq!(parameter_kind(11), ParameterKind::Angle);
        assert_eq!(parameter_kind(28), ParameterKind::Length);
        assert_eq!(parameter_kind(27), ParameterKind::Length);
        let g = Geometry::par4_nominal();
        let back = Geometry::from_vector(&g.to_vector()).unwrap();
        assert_eq!(g, back);
    }

    #[test]
    fn toml_round_trip_is_exact_in_file_units() {
        let mut g = Geometry::par4_nominal();
        g.chains[2].q_offset = 0.123_f64.to_radians();
        g.chains[1].forearm = 351.000_000_123;
        let text = g.to_toml_string("test");
        let back = Geometry::from_toml_str(&text).unwrap();
        for (a, b) in g.to_vector().iter().zip(back.to_vector()) {
            assert!((a - b).abs() <= 1e-15 * a.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn errors_name_the_key() {
        let text = Geometry::par4_nominal().to_toml_string("");
        let typo = text.replacen("forearm", "forarm", 1);
        let e = Geometry::from_toml_str(&typo).unwrap_err().to_string();
        assert!(e.contains("forarm"), "{e}");
        let negative = text.replacen("arm = 350.0", "arm = -350.0", 3);
        let e = Geometry::from_toml_str(&negative).unwrap_err().to_string();
        assert!(e.contains("arm0"), "{e}");
        let three = text.rsplit_once("[[chain]]").unwrap().0.to_owned();
        assert_eq!(
            Geometry::from_toml_str(&three).unwrap_err(),
            ModelError::ChainCount { found: 3 }
        );
        let mut nan = Geometry::par4_nominal();
        nan.chains[3].zp = f64::NAN;
        let e = nan.validate().unwrap_err().to_string();
        assert!(e.contains("zp3"), "{e}");
    }

    #[test]
    fn the_extended_vector_appends_the_tilts() {
        assert_eq!(EXTENDED_PARAMETER_NAMES[..PARAMETER_COUNT], PARAMETER_NAMES);
        for chain in 0..4 {
            let name = format!("tilt{chain}");
            assert_eq!(EXTENDED_PARAMETER_NAMES[tilt_index(chain)], name);
            assert_eq!(extended_parameter_index(&name), Some(29 + chain));
            // Not in the paper's K, whose indices must fit a 29-entry vector.
            assert_eq!(parameter_index(&name), None);
            assert_eq!(parameter_kind(tilt_index(chain)), ParameterKind::Angle);
        }
        assert_eq!(extended_parameter_index("h"), Some(28));
        assert_eq!(extended_parameter_index("tilt4"), None);
        let mut g = Geometry::par4_nominal();
        g.chains[1].tilt = 0.3_f64.to_radians();
        g.chains[3].tilt = -0.1_f64.to_radians();
        let k = g.to_extended_vector();
        assert_eq!(k[..PARAMETER_COUNT], g.to_vector());
        assert_eq!(k[30], g.chains[1].tilt);
        assert_eq!(g.parameter(32), g.chains[3].tilt);
        assert_eq!(Geometry::from_extended_vector(&k).unwrap(), g);
        // K alone is the paper's model: no tilt.
        assert!(!Geometry::from_vector(&g.to_vector()).unwrap().is_tilted());
        assert_eq!(
            Geometry::from_extended_vector(&k[..PARAMETER_COUNT]).unwrap_err(),
            ModelError::VectorLength {
                expected: EXTENDED_PARAMETER_COUNT,
                found: PARAMETER_COUNT
            }
        );
        assert_eq!(
            Geometry::from_vector(&k).unwrap_err(),
            ModelError::VectorLength {
                expected: PARAMETER_COUNT,
                found: EXTENDED_PARAMETER_COUNT
            }
        );
        let mut bad = k;
        bad[31] = f64::INFINITY;
        let e = Geometry::from_extended_vector(&bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tilt2"), "{e}");
    }

    #[test]
    fn tilt_is_an_optional_key_in_degrees() {
        let paper = Geometry::par4_nominal().to_toml_string("paper");
        assert!(!paper.contains("tilt"), "{paper}");
        let absent = Geometry::from_toml_str(&paper).unwrap();
        assert_eq!(absent.tilts(), [0.0; 4]);
        let one = paper.replacen("forearm = 350.0\n", "forearm = 350.0\ntilt = 0.25\n", 1);
        let g = Geometry::from_toml_str(&one).unwrap();
        assert!((g.chains[0].tilt.to_degrees() - 0.25).abs() < 1e-15);
        assert_eq!(g.chains[1].tilt, 0.0);
        // A tilted geometry writes every chain's tilt and reads back.
        let mut tilted = Geometry::par4_nominal();
        for (c, t) in tilted.chains.iter_mut().zip([0.25, -0.18, 0.12, -0.3_f64]) {
            c.tilt = t.to_radians();
        }
        let text = tilted.to_toml_string("tilted");
        assert_eq!(text.matches("\ntilt = ").count(), 4, "{text}");
        let back = Geometry::from_toml_str(&text).unwrap();
        for (a, b) in tilted.tilts().iter().zip(back.tilts()) {
            assert!((a - b).abs() <= 1e-15 * a.abs(), "{a} vs {b}");
        }
        for (bad, needle) in [
            ("tilt = nan", "tilt0"),
            ("tilt = inf", "tilt0"),
            ("tilt = \"0.1\"", "tilt"),
            ("tlit = 0.1", "tlit"),
        ] {
            let text = paper.replacen("forearm = 350.0\n", &format!("forearm = 350.0\n{bad}\n"), 1);
            let e = Geometry::from_toml_str(&text).unwrap_err().to_string();
            assert!(e.contains(needle), "{bad}: {e}");
        }
    }
}
