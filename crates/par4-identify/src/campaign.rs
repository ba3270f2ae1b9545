//! A measured campaign, validated once: the joint readings of every pose, the tracker's point
//! of each, their ids and how many shots each point combines. Every identification takes one.

use par4_model::Joints;

use crate::{IdentifyError, Measurements};

/// The measurements of a calibration campaign: for row k, the joint readings `joints()[k]`
/// (rad) and the tracker's point `points()[k]` (mm, tracker frame).
///
/// Built by [`Campaign::new`] or [`Campaign::from_measurements`], which refuse rows of
/// different counts and any value that is not a finite number, naming the row: a NaN would
/// otherwise reach the registration of the tracker frame and lose every row with it.
#[derive(Debug, Clone, PartialEq)]
pub struct Campaign {
    joints: Vec<Joints>,
    points: Vec<[f64; 3]>,
    ids: Vec<Option<String>>,
    shots: Vec<usize>,
}

impl Campaign {
    /// A campaign of the given joint readings and points, without ids.
    pub fn new(joints: Vec<Joints>, points: Vec<[f64; 3]>) -> Result<Self, IdentifyError> {
        let n = joints.len();
        Self::with_ids(joints, points, vec![None; n])
    }

    /// A campaign whose rows carry ids (`ids[k]` names row k in messages).
    pub fn with_ids(
        joints: Vec<Joints>,
        points: Vec<[f64; 3]>,
        ids: Vec<Option<String>>,
    ) -> Result<Self, IdentifyError> {
        if joints.len() != points.len() || ids.len() != joints.len() {
            return Err(IdentifyError::LengthMismatch {
                joints: joints.len(),
                points: points.len().min(ids.len()),
            });
        }
        for (row, (q, p)) in joints.iter().zip(&points).enumerate() {
            if !(q.0.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
                return Err(IdentifyError::NonFinite {
                    row,
                    id: ids[row].clone(),
                    joints_deg: q.0.map(f64::to_degrees),
                    point: *p,
                });
            }
        }
        let shots = vec![1; joints.len()];
        Ok(Self {
            joints,
            points,
            ids,
            shots,
        })
    }

    /// The campaign of a file's measurements, with their ids and shot counts.
    pub fn from_measurements(measurements: &Measurements) -> Result<Self, IdentifyError> {
        let mut campaign = Self::with_ids(
            measurements.joints(),
            measurements.points(),
            measurements.rows.iter().map(|m| m.id.clone()).collect(),
        )?;
        campaign.shots = measurements.rows.iter().map(|m| m.shots).collect();
        Ok(campaign)
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// Whether the campaign has no row.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// The joint readings (rad), in row order.
    pub fn joints(&self) -> &[Joints] {
        &self.joints
    }

    /// The measured points (mm, tracker frame), in row order.
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The ids, in row order (`None` for a row without one).
    pub fn ids(&self) -> &[Option<String>] {
        &self.ids
    }

    /// The id of row k, if it has one.
    pub fn id(&self, row: usize) -> Option<String> {
        self.ids.get(row).cloned().flatten()
    }

    /// How many shots each row's point combines (1 for a single shot).
    pub fn shots(&self) -> &[usize] {
        &self.shots
    }

    /// The rows `rows` (in that order) as a campaign of their own.
    pub(crate) fn subset(&self, rows: &[usize]) -> Self {
        Self {
            joints: rows.iter().map(|&k| self.joints[k]).collect(),
            points: rows.iter().map(|&k| self.points[k]).collect(),
            ids: rows.iter().map(|&k| self.ids[k].clone()).collect(),
            shots: rows.iter().map(|&k| self.shots[k]).collect(),
        }
    }

    /// Checks that every pair is two distinct rows whose measured distance is a finite number,
    /// and that there are at least `parameters` of them.
    pub(crate) fn check_pairs(
        &self,
        pairs: &[(usize, usize)],
        parameters: usize,
    ) -> Result<(), IdentifyError> {
        let rows = self.len();
        for (pair, &(a, b)) in pairs.iter().enumerate() {
            if a >= rows || b >= rows {
                return Err(IdentifyError::PairOutOfRange { pair, a, b, rows });
            }
            if a == b {
                return Err(IdentifyError::PairWithItself { pair, row: a });
            }
            // Finite coordinates beyond about 1e154 mm overflow when squared: the residuals
            // could not be evaluated, and the solver would report that as a numerical failure.
            if !point_distance(self.points[a], self.points[b]).is_finite() {
                return Err(IdentifyError::DistanceOverflow { pair, a, b });
            }
        }
        if pairs.len() < parameters {
            return Err(IdentifyError::TooFewResiduals {
                residuals: pairs.len(),
                parameters,
            });
        }
        Ok(())
    }
}

/// The rows and pairs of a campaign restricted to some of its rows: the pairs between kept
/// rows, renumbered, and the original index of each kept pair and row.
pub(crate) struct SubCampaign {
    pub(crate) campaign: Campaign,
    pub(crate) pairs: Vec<(usize, usize)>,
    pub(crate) kept_pairs: Vec<usize>,
}

impl SubCampaign {
    pub(crate) fn of(campaign: &Campaign, rows: &[usize], pairs: &[(usize, usize)]) -> Self {
        let mut renumbered = vec![usize::MAX; campaign.len()];
        for (j, &k) in rows.iter().enumerate() {
            renumbered[k] = j;
        }
        let (mut kept_pairs, mut sub_pairs) = (Vec::new(), Vec::new());
        for (p, &(a, b)) in pairs.iter().enumerate() {
            let (ja, jb) = (renumbered[a], renumbered[b]);
            if ja != usize::MAX && jb != usize::MAX {
                kept_pairs.push(p);
                sub_pairs.push((ja, jb));
            }
        }
        Self {
            campaign: campaign.subset(rows),
            pairs: sub_pairs,
            kept_pairs,
        }
    }
}

/// Whether `a` and `b` hold the same numbers, bit for bit.
pub(crate) fn bits_equal(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// The Euclidean distance between two points (mm).
pub(crate) fn point_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}
