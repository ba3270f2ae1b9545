//! Batch kinematics: the IKM of many poses at a time, laid out so that the compiler vectorises
//! across poses, and the warm-started FKM of many joint readings.
//!
//! The IKM kernel works on `LANES` poses at once in structure-of-arrays form. Its only
//! transcendental functions are sin/cos of theta and atan of the half-angle tangent, which are
//! evaluated with branch-free Cephes polynomials (accurate to about 1 ulp) instead of libm calls,
//! which would stop vectorisation. Lanes the kernel cannot handle exactly (an unreachable pose,
//! |theta| > pi/4 for the polynomials, a badly conditioned root formula) are redone by the
//! scalar [`Kinematics::ikm`], so the batch and scalar results agree.

use crate::{Joints, Kinematics, ModelError, Pose};

const LANES: usize = 8;

impl Kinematics {
    /// The IKM of every pose in `poses`, written to `out`. Allocates nothing.
    ///
    /// On failure, returns the error of the first failing pose wrapped with its index; `out`
    /// then holds valid joints only before that index.
    ///
    /// # Panics
    /// If `out` is shorter than `poses` (a programmer error).
    pub fn ikm_batch(&self, poses: &[Pose], out: &mut [Joints]) -> Result<(), ModelError> {
        assert!(
            out.len() >= poses.len(),
            "ikm_batch: output shorter than input"
        );
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the CPU supports the features the function is compiled for.
                #[allow(unsafe_code)]
                return unsafe { self.ikm_batch_avx2(poses, out) };
            }
        }
        self.ikm_batch_portable(poses, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(unsafe_code)]
    unsafe fn ikm_batch_avx2(&self, poses: &[Pose], out: &mut [Joints]) -> Result<(), ModelError> {
        self.ikm_batch_portable(poses, out)
    }

    #[inline(always)]
    fn ikm_batch_portable(&self, poses: &[Pose], out: &mut [Joints]) -> Result<(), ModelError> {
        let mut chunks = poses.chunks_exact(LANES);
        let mut start = 0;
        for chunk in chunks.by_ref() {
            let chunk: &[Pose; LANES] = chunk.try_into().expect("chunks_exact gives LANES");
            let out_chunk: &mut [Joints; LANES] = (&mut out[start..start + LANES])
                .try_into()
                .expect("slice of LANES");
            let redo = self.ikm_lanes(chunk, out_chunk);
            if redo != 0 {
                for lane in 0..LANES {
                    if redo & (1 << lane) != 0 {
                        out_chunk[lane] =
                            self.ikm(&chunk[lane]).map_err(|e| ModelError::Batch {
                                index: start + lane,
                                source: Box::new(e),
                            })?;
                    }
                }
            }
            start += LANES;
        }
        for (k, pose) in chunks.remainder().iter().enumerate() {
            out[start + k] = self.ikm(pose).map_err(|e| ModelError::Batch {
                index: start + k,
                source: Box::new(e),
            })?;
        }
        Ok(())
    }

    /// The vector kernel: returns a bit mask of the lanes to redo with the scalar IKM.
    ///
    /// Every loop runs over lanes with no loop-carried state, so each one becomes a few vector
    /// instructions; the flags are reduced to a mask only at the end.
    #[inline(always)]
    fn ikm_lanes(&self, poses: &[Pose; LANES], out: &mut [Joints; LANES]) -> u32 {
        let h = self.geometry().h;
        let x: [f64; LANES] = std::array::from_fn(|l| poses[l].x);
        let y: [f64; LANES] = std::array::from_fn(|l| poses[l].y);
        let z: [f64; LANES] = std::array::from_fn(|l| poses[l].z);
        let theta: [f64; LANES] = std::array::from_fn(|l| poses[l].theta);
        let mut bad = [0u64; LANES];
        let mut far_x = [0.0; LANES];
        let mut far_y = [0.0; LANES];
        for l in 0..LANES {
            let (s, c) = sin_cos_small(theta[l]);
            far_x[l] = x[l] - h * s;
            far_y[l] = y[l] + h * c;
            // The polynomials hold for |theta| <= pi/4; this also catches NaN.
            bad[l] |= u64::from(!(theta[l].abs() <= std::f64::consts::FRAC_PI_4));
        }
        let mut q = [[0.0; LANES]; 4];
        for (i, chain) in self.chains.iter().enumerate() {
            let two_l = 2.0 * chain.arm;
            let (bx, by) = if chain.on_far_side {
                (&far_x, &far_y)
            } else {
                (&x, &y)
            };
            for l in 0..LANES {
                let dx = bx[l] - chain.p[0];
                let dy = by[l] - chain.p[1];
                let dz = z[l] - chain.p[2];
                let ci = two_l * dz;
                let cj = -two_l * (dx * chain.cos_alpha + dy * chain.sin_alpha);
                let ck = chain.arm_sq_minus_forearm_sq + dx * dx + dy * dy + dz * dz;
                let discriminant = ci * ci + cj * cj - ck * ck;
                let root = discriminant.max(0.0).sqrt();
                let den = root - ci;
                // Same test as the scalar path: the quotient is used when `root - I` does not cancel.
                let good = discriminant >= 0.0 && den > 0.25 * (root + ci.abs());
                bad[l] |= u64::from(!good);
                q[i][l] = 2.0 * atan((cj + ck) / den) - chain.q_offset;
            }
        }
        for l in 0..LANES {
            out[l] = Joints([q[0][l], q[1][l], q[2][l], q[3][l]]);
        }
        let mut mask = 0u32;
        for (l, b) in bad.iter().enumerate() {
            mask |= (*b as u32) << l;
        }
        mask
    }

    /// The warm-started FKM of every joint reading, each from its own guess. Allocates nothing.
    ///
    /// # Panics
    /// If `guesses` or `out` is shorter than `joints` (a programmer error).
    pub fn fkm_batch(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        assert!(
            guesses.len() >= joints.len() && out.len() >= joints.len(),
            "fkm_batch: short slices"
        );
        for (index, (q, guess)) in joints.iter().zip(guesses).enumerate() {
            out[index] = self.fkm(q, guess).map_err(|e| ModelError::Batch {
                index,
                source: Box::new(e),
            })?;
        }
        Ok(())
    }
}

/// sin and cos of any angle: Cody-Waite reduction by pi/2 then the polynomials, which is
/// several times faster than libm for the angles of a robot; libm beyond |x| = 1e5.
#[inline(always)]
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    if x.abs() <= std::f64::consts::FRAC_PI_4 {
        return sin_cos_small(x);
    }
    if !(x.abs() < 1e5) {
        return x.sin_cos();
    }
    // pi/2 split so that k * PIO2_HI is exact for |k| < 2^20.
    const PIO2_HI: f64 = 1.570_796_326_734_125_6;
    const PIO2_LO: f64 = 6.077_100_506_506_192e-11;
    let k = (x * std::f64::consts::FRAC_2_PI).round();
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let (s, c) = sin_cos_small(r);
    match (k as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[allow(
    clippy::excessive_precision,
    reason = "the Cephes coefficients, as published"
)]
/// sin and cos for |x| <= pi/4 (Cephes sin.c / cos.c coefficients, no range reduction).
#[inline(always)]
fn sin_cos_small(x: f64) -> (f64, f64) {
    const S: [f64; 6] = [
        1.589_623_015_765_465_7e-10,
        -2.505_074_776_285_780_7e-8,
        2.755_731_362_138_572_5e-6,
        -1.984_126_982_958_953_9e-4,
        8.333_333_333_322_118_6e-3,
        -1.666_666_666_666_663_1e-1,
    ];
    const C: [f64; 6] = [
        -1.135_853_652_138_768_2e-11,
        2.087_570_084_197_473_2e-9,
        -2.755_731_417_929_673_9e-7,
        2.480_158_728_885_170_5e-5,
        -1.388_888_888_887_305_6e-3,
        4.166_666_666_666_659_3e-2,
    ];
    let zz = x * x;
    let ps = ((((S[0] * zz + S[1]) * zz + S[2]) * zz + S[3]) * zz + S[4]) * zz + S[5];
    let pc = ((((C[0] * zz + C[1]) * zz + C[2]) * zz + C[3]) * zz + C[4]) * zz + C[5];
    (x + x * zz * ps, 1.0 - 0.5 * zz + zz * zz * pc)
}

#[allow(
    clippy::excessive_precision,
    reason = "the Cephes coefficients, as published"
)]
/// atan on the whole real line (Cephes atan.c), branch-free so that it vectorises.
#[inline(always)]
pub(crate) fn atan(t: f64) -> f64 {
    const P: [f64; 5] = [
        -8.750_608_600_031_904e-1,
        -1.615_753_718_733_365e1,
        -7.500_855_792_314_705e1,
        -1.228_866_684_490_136_2e2,
        -6.485_021_904_942_025e1,
    ];
    const Q: [f64; 5] = [
        2.485_846_490_142_306_4e1,
        1.650_270_098_316_988_6e2,
        4.328_810_604_912_902_5e2,
        4.853_903_996_359_137e2,
        1.945_506_571_482_614e2,
    ];
    const TAN_3PI_8: f64 = 2.414_213_562_373_095;
    const MOREBITS: f64 = 6.123_233_995_736_766e-17;
    let a = t.abs();
    let big = a > TAN_3PI_8;
    let mid = a > 0.66;
    let base = if big {
        std::f64::consts::FRAC_PI_2
    } else if mid {
        std::f64::consts::FRAC_PI_4
    } else {
        0.0
    };
    let extra = if big {
        MOREBITS
    } else if mid {
        0.5 * MOREBITS
    } else {
        0.0
    };
    let r = if big {
        -1.0 / a
    } else if mid {
        (a - 1.0) / (a + 1.0)
    } else {
        a
    };
    let z = r * r;
    let p = (((P[0] * z + P[1]) * z + P[2]) * z + P[3]) * z + P[4];
    let q = ((((z + Q[0]) * z + Q[1]) * z + Q[2]) * z + Q[3]) * z + Q[4];
    let v = base + (r * (z * p / q) + r + extra);
    v.copysign(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_atan_matches_libm() {
        let mut worst = 0.0_f64;
        for k in -20000..=20000 {
            let t = (k as f64 / 1000.0).powi(3);
            let err = (atan(t) - t.atan()).abs() / t.atan().abs().max(1e-300);
            worst = worst.max(err);
        }
        assert!(worst < 4e-16, "worst relative error {worst:e}");
        assert_eq!(atan(0.0), 0.0);
        assert!((atan(1e300) - std::f64::consts::FRAC_PI_2).abs() < 1e-16);
    }

    #[test]
    fn reduced_sin_cos_matches_libm() {
        let mut worst = 0.0_f64;
        for k in -200000..=200000 {
            let x = k as f64 * 1e-4 * std::f64::consts::PI;
            let (s, c) = sin_cos(x);
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
        }
        assert!(worst < 2e-15, "worst error {worst:e}");
    }

    #[test]
    fn polynomial_sin_cos_matches_libm() {
        let mut worst = 0.0_f64;
        for k in -10000..=10000 {
            let x = k as f64 / 10000.0 * std::f64::consts::FRAC_PI_4;
            let (s, c) = sin_cos_small(x);
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
        }
        assert!(worst < 3e-16, "worst error {worst:e}");
    }
}
