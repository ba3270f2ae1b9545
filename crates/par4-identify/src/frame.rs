//! The tracker frame: rigid transforms, the Z-Y-X angles of eq. 23 with their derivatives,
//! and the closed-form registration of two point sets (paper eq. 22-25).
//!
//! The tracker measures B'0 in its own frame, whose placement relative to the robot base R0 is
//! unknown: it is the rigid transform x_tracker = R(phi, gamma, psi) x_base + origin with
//! R = Rz(phi) Ry(gamma) Rx(psi). Given the same points in both frames, the transform that
//! minimises sum |R from_i + t - to_i|^2 has a closed form (Kabsch, Horn): with both sets
//! centred on their centroids and H = sum from_i to_i^T = U S V^T,
//!
//! R = V diag(1, 1, d) U^T,  d = sign det(V U^T),  t = mean(to) - R mean(from).
//!
//! The factor d is the reflection fix: without it, noisy or mirrored data can give an
//! orthogonal matrix of determinant -1, which no rigid motion of a tracker can produce.

use nalgebra::{Matrix3, Vector3};

use crate::{IdentifyError, RegistrationFailure};

/// Points whose spread off their best line is below this fraction of their extent are treated
/// as collinear: the rotation about that line is then undetermined.
const COLLINEAR_TOLERANCE: f64 = 1e-9;

/// A rigid transform p -> R p + t that maps points of a `from` frame into a `to` frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    /// The rotation R (orthonormal, determinant +1).
    pub rotation: Matrix3<f64>,
    /// The translation t (mm): the origin of the `from` frame seen in the `to` frame.
    pub translation: Vector3<f64>,
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::identity()
    }
}

impl RigidTransform {
    /// The transform that changes nothing.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// R p + t.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.rotation * Vector3::from(p) + self.translation;
        [q.x, q.y, q.z]
    }

    /// The transform from `to` back to `from`: p -> R^T (p - t).
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// The transform of eq. 23: R = Rz(phi) Ry(gamma) Rx(psi) (angles in rad), t = `origin` (mm).
    pub fn from_euler_zyx(phi: f64, gamma: f64, psi: f64, origin: [f64; 3]) -> Self {
        Self {
            rotation: rz(phi) * ry(gamma) * rx(psi),
            translation: Vector3::from(origin),
        }
    }

    /// The angles (phi, gamma, psi) of [`RigidTransform::from_euler_zyx`], with phi and psi in
    /// [-pi, pi] and gamma in [-pi/2, pi/2].
    ///
    /// At gamma = +-pi/2 only phi - psi (or phi + psi) is defined; psi is then set to 0 and phi
    /// carries the whole rotation about z, so the angles always rebuild the same rotation.
    pub fn euler_zyx(&self) -> (f64, f64, f64) {
        let r = &self.rotation;
        let cos_gamma = r[(2, 1)].hypot(r[(2, 2)]);
        let gamma = (-r[(2, 0)]).atan2(cos_gamma);
        let psi = if cos_gamma < 1e-12 {
            0.0
        } else {
            r[(2, 1)].atan2(r[(2, 2)])
        };
        // Taking phi from R Rx(psi)^T Ry(gamma)^T = Rz(phi), rather than from the first column
        // of R, keeps phi consistent with the psi chosen near the singularity.
        let m = r * rx(psi).transpose() * ry(gamma).transpose();
        let phi = m[(1, 0)].atan2(m[(0, 0)]);
        (phi, gamma, psi)
    }
}

/// R = Rz(phi) Ry(gamma) Rx(psi) (eq. 23) and its partial derivatives with respect to phi,
/// gamma and psi.
pub(crate) fn frame_rotation(phi: f64, gamma: f64, psi: f64) -> [Matrix3<f64>; 4] {
    let (rz, drz) = (rz(phi), rz_derivative(phi));
    let (ry, dry) = (ry(gamma), ry_derivative(gamma));
    let (rx, drx) = (rx(psi), rx_derivative(psi));
    [rz * ry * rx, drz * ry * rx, rz * dry * rx, rz * ry * drx]
}

fn rz_derivative(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0)
}

fn ry_derivative(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(-s, 0.0, c, 0.0, 0.0, 0.0, -c, 0.0, -s)
}

fn rx_derivative(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(0.0, 0.0, 0.0, 0.0, -s, -c, 0.0, c, -s)
}

fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// The best rigid transform between two point sets and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// Maps `from` into `to`.
    pub transform: RigidTransform,
    /// |R from_i + t - to_i| (mm), per point.
    pub residuals_mm: Vec<f64>,
    /// Root mean square of the residuals (mm).
    pub rms_mm: f64,
    /// Mean of the residuals (mm).
    pub mean_mm: f64,
    /// Largest residual (mm).
    pub max_mm: f64,
}

/// The rigid transform minimising sum |R from_i + t - to_i|^2 (closed form, see the module
/// documentation), with its residuals.
///
/// Errors ([`IdentifyError::Registration`]): sets of different lengths, fewer than 3 points, a
/// non-finite coordinate (naming the set and the index), a set whose points are all collinear
/// or coincident (the rotation would not be unique), or an SVD that does not converge.
pub fn register_points(from: &[[f64; 3]], to: &[[f64; 3]]) -> Result<Registration, IdentifyError> {
    let fail = |reason| Err(IdentifyError::Registration(reason));
    if from.len() != to.len() {
        return fail(RegistrationFailure::Sizes {
            from: from.len(),
            to: to.len(),
        });
    }
    if from.len() < 3 {
        return fail(RegistrationFailure::TooFew { count: from.len() });
    }
    check_finite(from, "from")?;
    check_finite(to, "to")?;
    let from_centroid = centroid(from);
    let to_centroid = centroid(to);
    check_not_collinear(from, &from_centroid, "from")?;
    check_not_collinear(to, &to_centroid, "to")?;

    let mut h = Matrix3::<f64>::zeros();
    for (p, q) in from.iter().zip(to) {
        h += (Vector3::from(*p) - from_centroid) * (Vector3::from(*q) - to_centroid).transpose();
    }
    if !h.iter().all(|v| v.is_finite()) {
        return fail(RegistrationFailure::Overflow { set: "from" });
    }
    // faer's SVD rather than nalgebra's: for 3x3 matrices nalgebra goes through the eigenvectors
    // of H^T H, which squares the condition number and costs digits on nearly planar sets.
    let svd = faer::Mat::<f64>::from_fn(3, 3, |i, j| h[(i, j)])
        .svd()
        .map_err(|_| IdentifyError::Registration(RegistrationFailure::Svd))?;
    let u = Matrix3::from_fn(|i, j| svd.U()[(i, j)]);
    let mut v = Matrix3::from_fn(|i, j| svd.V()[(i, j)]);
    if (v * u.transpose()).determinant() < 0.0 {
        // faer sorts the singular values in nonincreasing order, so column 2 belongs to the
        // smallest one: flipping it costs the least fit.
        v.set_column(2, &(-v.column(2)));
    }
    let rotation = v * u.transpose();
    let translation = to_centroid - rotation * from_centroid;
    let transform = RigidTransform {
        rotation,
        translation,
    };

    let residuals_mm: Vec<f64> = from
        .iter()
        .zip(to)
        .map(|(p, q)| (Vector3::from(transform.apply(*p)) - Vector3::from(*q)).norm())
        .collect();
    let n = residuals_mm.len() as f64;
    let rms_mm = (residuals_mm.iter().map(|r| r * r).sum::<f64>() / n).sqrt();
    let mean_mm = residuals_mm.iter().sum::<f64>() / n;
    let max_mm = residuals_mm.iter().copied().fold(0.0, f64::max);
    Ok(Registration {
        transform,
        residuals_mm,
        rms_mm,
        mean_mm,
        max_mm,
    })
}

fn check_finite(points: &[[f64; 3]], set: &'static str) -> Result<(), IdentifyError> {
    match points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        Some(index) => Err(IdentifyError::Registration(
            RegistrationFailure::NonFinite {
                set,
                index,
                point: points[index],
            },
        )),
        None => Ok(()),
    }
}

fn centroid(points: &[[f64; 3]]) -> Vector3<f64> {
    points
        .iter()
        .fold(Vector3::zeros(), |s, p| s + Vector3::from(*p))
        / points.len() as f64
}

/// Collinear points all lie on the line through their centroid and their farthest point, so
/// measuring the distances to that line decides.
fn check_not_collinear(
    points: &[[f64; 3]],
    centroid: &Vector3<f64>,
    set: &'static str,
) -> Result<(), IdentifyError> {
    let centred: Vec<Vector3<f64>> = points
        .iter()
        .map(|p| Vector3::from(*p) - centroid)
        .collect();
    // The farthest point by its squared length (a plain comparison: a total order per
    // comparison made a dependency chain that cost half of a registration).
    let (mut far, mut far_squared, mut finite) = (Vector3::zeros(), 0.0, true);
    for c in &centred {
        let squared = c.norm_squared();
        finite &= squared.is_finite();
        if squared > far_squared {
            (far, far_squared) = (*c, squared);
        }
    }
    let extent = far.norm();
    if !(finite && extent.is_finite()) {
        return Err(IdentifyError::Registration(RegistrationFailure::Overflow {
            set,
        }));
    }
    let off_line = if extent > 0.0 {
        let axis = far / extent;
        centred
            .iter()
            .map(|c| (c - axis * c.dot(&axis)).norm_squared())
            .fold(0.0, f64::max)
            .sqrt()
    } else {
        0.0
    };
    if extent == 0.0 || off_line <= COLLINEAR_TOLERANCE * extent {
        return Err(IdentifyError::Registration(
            RegistrationFailure::Collinear {
                set,
                extent_mm: extent,
                off_line_mm: off_line,
            },
        ));
    }
    Ok(())
}
