//! Batch kinematics: the IKM and the warm-started FKM of many poses at a time, in lane kernels
//! that the compiler vectorises across poses, chosen at run time for the CPU.
//!
//! Both kernels work on 8 or 16 poses at once in structure-of-arrays form: every loop runs over
//! lanes with no loop-carried state and no branch (conditions become selects), so each becomes
//! a handful of vector instructions. They are compiled for AVX-512 and for AVX2+FMA, the IKM
//! also for the baseline target, and [`Isa::detect`] picks one per
//! call; without AVX2 the FKM is the scalar loop, which is faster there. Lanes a kernel cannot
//! handle exactly are redone by the scalar path, so that the batch and scalar results agree and
//! errors are the scalar ones.
//!
//! - IKM: the only transcendental functions are sin/cos of theta and the arc tangent of the
//!   half-angle tangent, evaluated with branch-free Cephes polynomials; the arc tangent works on
//!   the numerator and denominator directly (homogeneous polynomials), so each chain costs one
//!   square root and one division. Redone by the scalar IKM: unreachable poses,
//!   |theta| > pi/4, a root formula that cancels, operands outside the range of the homogeneous
//!   form.
//! - FKM: the Newton iteration of [`Kinematics::fkm`] operation for operation (the same closure
//!   residuals, Jacobian, adjugate solve and stopping rule, without fused multiply-adds), so
//!   that a lane follows the same iterates as the scalar path. Redone by the scalar FKM: lanes
//!   that are not done within [`FKM_LANE_ITERATIONS`], and any lane that meets a non-finite
//!   value, a near-singular Jacobian (tested slightly more strictly than the scalar path does)
//!   or a diverging step.
//!
//! Both handle tilted motor axes (the extension of the model) natively: the IKM takes I from
//! d . w_i instead of d_z, the FKM computes the tilted arm tips once per group. The IKM chooses
//! the formulas once per call, the FKM once per group, outside the lane loops.

use crate::kinematics::theta_free_top_adjugate;
use crate::scalar::{atan2_positive, atan2_positive_in_range, sin_cos_lanes, sin_cos_poly};
use crate::{FkmOptions, Joints, Kinematics, ModelError, Pose};

/// Readings per FKM kernel call: one AVX-512 register of f64, two AVX2 registers. Every lane
/// runs until the slowest of its group is done, so wider groups waste more iterations (16
/// lanes measured 60 % slower with AVX-512).
///
/// The IKM takes its width `N` as a parameter: 16 with AVX-512 (two registers per array hide
/// more of the latency of the square roots and divisions: 6 % faster than 8), 8 with AVX2 (16
/// spill: 5 % slower).
const LANES: usize = 8;

/// Newton iterations the FKM lane kernel runs before handing its unfinished lanes to the scalar
/// FKM. Every lane of a group runs until the slowest is done, so a long budget would let one
/// hard pose slow down seven easy ones. The warm starts of identification (5 mm off) need 3
/// or 4.
const FKM_LANE_ITERATIONS: usize = 8;

/// The instruction sets the kernels are compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) enum Isa {
    /// AVX-512 F/DQ/VL with FMA: one register per lane array.
    Avx512,
    /// AVX2 with FMA.
    Avx2,
    /// Whatever the crate is compiled for (SSE2 on a default x86-64 build).
    Portable,
}

impl Isa {
    /// The best instruction set this CPU supports (the detection is cached by std).
    pub(crate) fn detect() -> Self {
        Self::supported()[0]
    }

    /// Every instruction set this CPU supports, best first.
    pub(crate) fn supported() -> &'static [Isa] {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            let avx512 = avx2
                && std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl");
            if avx512 {
                return &[Isa::Avx512, Isa::Avx2, Isa::Portable];
            }
            if avx2 {
                return &[Isa::Avx2, Isa::Portable];
            }
        }
        &[Isa::Portable]
    }
}

impl Kinematics {
    /// The IKM of every pose in `poses`, written to `out`. Allocates nothing.
    ///
    /// On failure, returns the error of the first failing pose wrapped with its index; `out`
    /// then holds valid joints only before that index.
    ///
    /// # Panics
    /// If `out` is shorter than `poses` (a programmer error).
    pub fn ikm_batch(&self, poses: &[Pose], out: &mut [Joints]) -> Result<(), ModelError> {
        self.ikm_batch_on(Isa::detect(), poses, out)
    }

    /// [`Self::ikm_batch`] with the kernel compiled for `isa`.
    ///
    /// # Panics
    /// If the CPU does not support `isa`, or `out` is shorter than `poses`.
    pub(crate) fn ikm_batch_on(
        &self,
        isa: Isa,
        poses: &[Pose],
        out: &mut [Joints],
    ) -> Result<(), ModelError> {
        assert!(
            out.len() >= poses.len(),
            "ikm_batch: output shorter than input"
        );
        assert!(Isa::supported().contains(&isa), "{isa:?} not supported");
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the assertion above checked that the CPU has the features.
            #[allow(unsafe_code)]
            Isa::Avx512 => unsafe { self.ikm_batch_avx512(poses, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the assertion above checked that the CPU has the features.
            #[allow(unsafe_code)]
            Isa::Avx2 => unsafe { self.ikm_batch_avx2(poses, out) },
            _ if self.tilted => self.ikm_groups::<false, 8, true>(poses, out),
            _ => self.ikm_groups::<false, 8, false>(poses, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512dq,avx512vl")]
    #[allow(unsafe_code)]
    unsafe fn ikm_batch_avx512(
        &self,
        poses: &[Pose],
        out: &mut [Joints],
    ) -> Result<(), ModelError> {
        if self.tilted {
            self.ikm_groups::<true, 16, true>(poses, out)
        } else {
            self.ikm_groups::<true, 16, false>(poses, out)
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(unsafe_code)]
    unsafe fn ikm_batch_avx2(&self, poses: &[Pose], out: &mut [Joints]) -> Result<(), ModelError> {
        if self.tilted {
            self.ikm_groups::<true, 8, true>(poses, out)
        } else {
            self.ikm_groups::<true, 8, false>(poses, out)
        }
    }

    /// Runs the lane kernel on groups of `N` poses (the last one padded by repeating its
    /// last pose) and redoes the lanes it refused with the scalar IKM, in order, so that the
    /// first error is the one of the first failing pose.
    ///
    /// `FUSED`: whether the polynomials use fused multiply-adds (only where the CPU has them:
    /// elsewhere `mul_add` is a slow library call). `TILTED`: the formulas with tilted motor
    /// axes, chosen here, once per call, so that each kernel keeps its joints in registers.
    #[inline(always)]
    fn ikm_groups<const FUSED: bool, const N: usize, const TILTED: bool>(
        &self,
        poses: &[Pose],
        out: &mut [Joints],
    ) -> Result<(), ModelError> {
        let redo = |mask: u32, start: usize, group: &[Pose], out: &mut [Joints]| {
            for (lane, pose) in group.iter().enumerate() {
                if mask & (1 << lane) != 0 {
                    out[lane] = self.ikm(pose).map_err(|e| ModelError::Batch {
                        index: start + lane,
                        source: Box::new(e),
                    })?;
                }
            }
            Ok(())
        };
        let mut groups = poses.chunks_exact(N);
        let mut start = 0;
        for group in groups.by_ref() {
            let group: &[Pose; N] = group.try_into().expect("chunks_exact gives N");
            let out_group: &mut [Joints; N] =
                (&mut out[start..start + N]).try_into().expect("slice of N");
            let mask = self.ikm_lanes::<FUSED, N, TILTED>(group, out_group);
            if mask != 0 {
                redo(mask, start, group, out_group)?;
            }
            start += N;
        }
        let rest = groups.remainder();
        if let Some(last) = rest.last() {
            let mut padded = [*last; N];
            padded[..rest.len()].copy_from_slice(rest);
            let mut found = [Joints::default(); N];
            let mask =
                self.ikm_lanes::<FUSED, N, TILTED>(&padded, &mut found) & ((1 << rest.len()) - 1);
            // Copied out even on error: the joints before the failing pose are valid.
            let result = redo(mask, start, rest, &mut found);
            out[start..start + rest.len()].copy_from_slice(&found[..rest.len()]);
            result?;
        }
        Ok(())
    }

    /// The IKM lane kernel: writes all lanes and returns a bit mask of the lanes to redo with the
    /// scalar IKM.
    #[inline(always)]
    fn ikm_lanes<const FUSED: bool, const N: usize, const TILTED: bool>(
        &self,
        poses: &[Pose; N],
        out: &mut [Joints; N],
    ) -> u32 {
        let h = self.geometry().h;
        let x: [f64; N] = std::array::from_fn(|l| poses[l].x);
        let y: [f64; N] = std::array::from_fn(|l| poses[l].y);
        let z: [f64; N] = std::array::from_fn(|l| poses[l].z);
        let theta: [f64; N] = std::array::from_fn(|l| poses[l].theta);
        let mut bad = [false; N];
        let mut far_x = [0.0; N];
        let mut far_y = [0.0; N];
        for l in 0..N {
            let (s, c) = sin_cos_poly::<FUSED>(theta[l]);
            far_x[l] = x[l] - h * s;
            far_y[l] = y[l] + h * c;
            // The polynomials hold for |theta| <= pi/4; this also catches NaN.
            bad[l] = !(theta[l].abs() <= std::f64::consts::FRAC_PI_4);
        }
        // One call per chain rather than a loop, so that the four joint arrays stay in
        // registers for the transposition into `out` (measured 7 % faster).
        let c = &self.chains;
        let q = [
            joint_lanes::<FUSED, N, TILTED>(&c[0], &x, &y, &z, &mut bad),
            joint_lanes::<FUSED, N, TILTED>(&c[1], &x, &y, &z, &mut bad),
            joint_lanes::<FUSED, N, TILTED>(&c[2], &far_x, &far_y, &z, &mut bad),
            joint_lanes::<FUSED, N, TILTED>(&c[3], &far_x, &far_y, &z, &mut bad),
        ];
        for l in 0..N {
            out[l] = Joints([q[0][l], q[1][l], q[2][l], q[3][l]]);
        }
        lane_mask(&bad)
    }

    /// The warm-started FKM of every joint reading, each from its own guess: the same result as
    /// [`Self::fkm`] on each, in lane kernels. Allocates nothing.
    ///
    /// On failure, returns the error of the first failing reading wrapped with its index; `out`
    /// then holds valid poses only before that index.
    ///
    /// # Panics
    /// If `guesses` or `out` is shorter than `joints` (a programmer error).
    pub fn fkm_batch(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        self.fkm_batch_on(Isa::detect(), joints, guesses, out)
    }

    /// [`Self::fkm_batch`] with the kernel compiled for `isa`.
    ///
    /// # Panics
    /// If the CPU does not support `isa`, or a slice is short.
    pub(crate) fn fkm_batch_on(
        &self,
        isa: Isa,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        assert!(
            guesses.len() >= joints.len() && out.len() >= joints.len(),
            "fkm_batch: short slices"
        );
        assert!(Isa::supported().contains(&isa), "{isa:?} not supported");
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the assertion above checked that the CPU has the features.
            #[allow(unsafe_code)]
            Isa::Avx512 => unsafe { self.fkm_batch_avx512(joints, guesses, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the assertion above checked that the CPU has the features.
            #[allow(unsafe_code)]
            Isa::Avx2 => unsafe { self.fkm_batch_avx2(joints, guesses, out) },
            // Without SSE4.1 (baseline x86-64) the lane kernel's round and floor are library
            // calls, and it measured slower than the scalar loop (185 against 158 ns per pose).
            _ => self.fkm_scalar_loop(joints, guesses, out),
        }
    }

    fn fkm_scalar_loop(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        for (index, (q, guess)) in joints.iter().zip(guesses).enumerate() {
            out[index] = self.fkm(q, guess).map_err(|e| ModelError::Batch {
                index,
                source: Box::new(e),
            })?;
        }
        Ok(())
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,avx512f,avx512dq,avx512vl")]
    #[allow(unsafe_code)]
    unsafe fn fkm_batch_avx512(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        if self.tilted {
            self.fkm_groups::<true>(joints, guesses, out)
        } else {
            self.fkm_groups::<false>(joints, guesses, out)
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(unsafe_code)]
    unsafe fn fkm_batch_avx2(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        if self.tilted {
            self.fkm_groups::<true>(joints, guesses, out)
        } else {
            self.fkm_groups::<false>(joints, guesses, out)
        }
    }

    /// As [`Self::ikm_groups`], for the FKM; `TILTED` chosen once per call, as there.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    #[inline(always)]
    fn fkm_groups<const TILTED: bool>(
        &self,
        joints: &[Joints],
        guesses: &[Pose],
        out: &mut [Pose],
    ) -> Result<(), ModelError> {
        let redo = |mask: u32, start: usize, q: &[Joints], guess: &[Pose], out: &mut [Pose]| {
            for lane in 0..q.len() {
                if mask & (1 << lane) != 0 {
                    out[lane] =
                        self.fkm(&q[lane], &guess[lane])
                            .map_err(|e| ModelError::Batch {
                                index: start + lane,
                                source: Box::new(e),
                            })?;
                }
            }
            Ok(())
        };
        let n = joints.len();
        let full = n - n % LANES;
        let mut start = 0;
        while start < full {
            let q: &[Joints; LANES] = joints[start..start + LANES].try_into().expect("LANES");
            let g: &[Pose; LANES] = guesses[start..start + LANES].try_into().expect("LANES");
            let o: &mut [Pose; LANES] = (&mut out[start..start + LANES]).try_into().expect("LANES");
            let mask = self.fkm_lanes::<TILTED>(q, g, o);
            if mask != 0 {
                redo(mask, start, q, g, o)?;
            }
            start += LANES;
        }
        let rest = n - full;
        if rest > 0 {
            let mut q = [joints[n - 1]; LANES];
            let mut g = [guesses[n - 1]; LANES];
            q[..rest].copy_from_slice(&joints[full..n]);
            g[..rest].copy_from_slice(&guesses[full..n]);
            let mut found = [Pose::default(); LANES];
            let mask = self.fkm_lanes::<TILTED>(&q, &g, &mut found) & ((1 << rest) - 1);
            // Copied out even on error: the poses before the failing reading are valid.
            let result = redo(mask, full, &q[..rest], &g[..rest], &mut found);
            out[full..n].copy_from_slice(&found[..rest]);
            result?;
        }
        Ok(())
    }

    /// The FKM lane kernel: [`Kinematics::fkm`]'s Newton iteration on [`LANES`] readings at once.
    /// Writes the lanes that converged and returns a bit mask of the others.
    ///
    /// Each expression is the scalar one in the same order, so a lane that converges here
    /// went through the scalar iterates; the structural zeros of df/dx (chains 0 and 1 do not
    /// see theta) are left out of the adjugate, which changes no rounding.
    #[inline(always)]
    fn fkm_lanes<const TILTED: bool>(
        &self,
        joints: &[Joints; LANES],
        guesses: &[Pose; LANES],
        out: &mut [Pose; LANES],
    ) -> u32 {
        let options = FkmOptions::default();
        let iterations = FKM_LANE_ITERATIONS.min(options.max_iterations);
        let h = self.geometry().h;
        let forearm_sq: [f64; 4] =
            std::array::from_fn(|i| self.chains[i].forearm * self.chains[i].forearm);
        // Lane state: `running` until `done` (converged) or failed.
        let mut done = [false; LANES];
        // The arm tips do not move while the plate is searched for.
        let (tips, mut running) = self.tip_lanes::<TILTED>(joints);
        let mut x: [[f64; LANES]; 4] = [
            std::array::from_fn(|l| guesses[l].x),
            std::array::from_fn(|l| guesses[l].y),
            std::array::from_fn(|l| guesses[l].z),
            std::array::from_fn(|l| guesses[l].theta),
        ];
        let mut previous_move = [f64::INFINITY; LANES];
        for _ in 0..iterations {
            if !running.iter().any(|&r| r) {
                break;
            }
            for l in 0..LANES {
                let (sin_t, cos_t, theta_in_range) = sin_cos_lanes(x[3][l]);
                let far = [x[0][l] - h * sin_t, x[1][l] + h * cos_t, x[2][l]];
                let near = [x[0][l], x[1][l], x[2][l]];
                let mut a = [[0.0; 4]; 4];
                let mut rhs = [0.0; 4];
                let mut finite = theta_in_range;
                for i in 0..4 {
                    let b = if i >= 2 { far } else { near };
                    let e = [
                        tips[i][0][l] - b[0],
                        tips[i][1][l] - b[1],
                        tips[i][2][l] - b[2],
                    ];
                    let f = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) - forearm_sq[i];
                    // The scalar path fails on an infinite residual; any non-finite value goes
                    // to it here.
                    finite &= f.is_finite();
                    rhs[i] = -f;
                    a[i] = [
                        -2.0 * e[0],
                        -2.0 * e[1],
                        -2.0 * e[2],
                        if i >= 2 {
                            2.0 * h * (e[0] * cos_t + e[1] * sin_t)
                        } else {
                            0.0
                        },
                    ];
                }
                let (step, regular) = solve4_theta_free_top(&a, rhs);
                let moved = (step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
                    .sqrt()
                    .max((h * step[3]).abs());
                let remaining_error =
                    moved * moved * (moved / (previous_move[l] * previous_move[l]));
                let converged = moved <= options.tolerance
                    || (moved < 1e-3 && remaining_error <= 0.01 * options.tolerance);
                let diverged = !moved.is_finite() || moved > 1e6;
                let run = running[l];
                for k in 0..4 {
                    x[k][l] = if run { x[k][l] + step[k] } else { x[k][l] };
                }
                let ok = finite && regular;
                done[l] |= run && ok && converged;
                running[l] = run && ok && !converged && !diverged;
                previous_move[l] = if run { moved } else { previous_move[l] };
            }
        }
        for l in 0..LANES {
            if done[l] {
                out[l] = Pose::new(x[0][l], x[1][l], x[2][l], x[3][l]);
            }
        }
        let not_done: [bool; LANES] = std::array::from_fn(|l| !done[l]);
        lane_mask(&not_done)
    }
}

impl Kinematics {
    /// The arm tips of [`LANES`] joint readings, and whether each lane's angles are in the range
    /// of the branch-free sin/cos.
    #[inline(always)]
    fn tip_lanes<const TILTED: bool>(
        &self,
        joints: &[Joints; LANES],
    ) -> ([[[f64; LANES]; 3]; 4], [bool; LANES]) {
        let mut tips = [[[0.0; LANES]; 3]; 4];
        let mut in_range = [true; LANES];
        for (i, chain) in self.chains.iter().enumerate() {
            for l in 0..LANES {
                let (s, c, ok) = sin_cos_lanes(joints[l].0[i] + chain.q_offset);
                let a = chain.arm_tip::<TILTED>(s, c);
                tips[i][0][l] = a[0];
                tips[i][1][l] = a[1];
                tips[i][2][l] = a[2];
                in_range[l] &= ok;
            }
        }
        (tips, in_range)
    }
}

/// The joint of one chain for `N` plate points: the lane loop of
/// [`Kinematics::ikm_lanes`]. Sets `bad` for the lanes to redo with the scalar IKM.
///
/// I, J, K, the discriminant and the root are computed as in
/// [`crate::kinematics::ChainConstants::joint`], in the same order, so they are the scalar
/// values exactly; only the arc tangent differs (by a few ulp). `TILTED`: I from d . w_i, as the
/// scalar IKM of a geometry with a tilted motor axis; without it, from d_z.
#[inline(always)]
fn joint_lanes<const FUSED: bool, const N: usize, const TILTED: bool>(
    chain: &crate::kinematics::ChainConstants,
    bx: &[f64; N],
    by: &[f64; N],
    bz: &[f64; N],
    bad: &mut [bool; N],
) -> [f64; N] {
    let two_l = 2.0 * chain.arm;
    let mut q = [0.0; N];
    for l in 0..N {
        let d = [bx[l] - chain.p[0], by[l] - chain.p[1], bz[l] - chain.p[2]];
        let du = d[0] * chain.cos_alpha + d[1] * chain.sin_alpha;
        let dw = if TILTED {
            d[0] * chain.w[0] + d[1] * chain.w[1] + d[2] * chain.w[2]
        } else {
            d[2]
        };
        let ci = two_l * dw;
        let cj = -two_l * du;
        let ck = chain.arm_sq_minus_forearm_sq + (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        let discriminant = ci * ci + cj * cj - ck * ck;
        // NaN for an unreachable pose, which fails the test below.
        let root = discriminant.sqrt();
        let den = root - ci;
        let num = cj + ck;
        // The scalar path switches to its second quotient when `root - I` cancels; so do we, by
        // handing such lanes over. `den > 0` follows, as atan2_positive needs.
        let good = den > 0.25 * (root + ci.abs()) && atan2_positive_in_range(num, den);
        bad[l] |= !good;
        q[l] = 2.0 * atan2_positive::<FUSED>(num, den) - chain.q_offset;
    }
    q
}

#[inline(always)]
fn lane_mask<const N: usize>(flags: &[bool; N]) -> u32 {
    let mut mask = 0u32;
    for (l, &f) in flags.iter().enumerate() {
        mask |= u32::from(f) << l;
    }
    mask
}

/// [`crate::kinematics::solve4`] for a matrix whose first two rows end in an exact zero (the
/// rows of chains 0 and 1 in df/dx), with the terms that multiply those zeros left out: every
/// other operation is the scalar one in the same order, so the step is the scalar step.
///
/// Also returns whether the matrix passes the scalar singularity test, |det| > 1e-12 of the
/// product of the row norms, checked in squares (no square root, no division) with a relative
/// margin of 1e-6 so that any matrix accepted here is also accepted by the scalar test.
#[inline(always)]
fn solve4_theta_free_top(a: &[[f64; 4]; 4], b: [f64; 4]) -> ([f64; 4], bool) {
    let (inv, det) = theta_free_top_adjugate(a);
    let norm_sq = |r: &[f64; 4]| r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3];
    let hadamard_sq = norm_sq(&a[0]) * norm_sq(&a[1]) * norm_sq(&a[2]) * norm_sq(&a[3]);
    let regular = det * det > (1e-12 * 1e-12 * (1.0 + 1e-6)) * hadamard_sq;
    let x = std::array::from_fn(|r| {
        inv[r][0] * b[0] + inv[r][1] * b[1] + inv[r][2] * b[2] + inv[r][3] * b[3]
    });
    (x, regular)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic generator, so that these tests need no strategy machinery.
    struct SplitMix(u64);

    impl SplitMix {
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            let unit = ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64;
            lo + (hi - lo) * unit
        }
    }

    /// The nominal Par4 with every length moved by up to 4 mm and every angle by up to 1 deg.
    fn perturbed(rng: &mut SplitMix) -> crate::Geometry {
        let mut k = crate::Geometry::par4_nominal().to_vector();
        for (i, v) in k.iter_mut().enumerate() {
            *v += match crate::parameter_kind(i) {
                crate::ParameterKind::Length => rng.uniform(-4.0, 4.0),
                crate::ParameterKind::Angle => rng.uniform(-1.0, 1.0).to_radians(),
            };
        }
        crate::Geometry::from_vector(&k).unwrap()
    }

    /// Workspace poses, theta up to 55 deg so that some lanes are handed to the scalar IKM.
    fn workspace_poses(model: &Kinematics, rng: &mut SplitMix, count: usize) -> Vec<Pose> {
        let limits = crate::WorkspaceLimits::default();
        let mut poses = Vec::with_capacity(count);
        while poses.len() < count {
            let pose = Pose::from_degrees(
                rng.uniform(-300.0, 300.0),
                rng.uniform(-330.0, 230.0),
                rng.uniform(-650.0, -200.0),
                rng.uniform(-55.0, 55.0),
            );
            if model.in_workspace(&pose, &limits) {
                poses.push(pose);
            }
        }
        poses
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    /// max(|dX|, h |dtheta|) relative to |B'0|: "1e-12 relative" for a pose.
    fn relative_pose_error(a: &Pose, b: &Pose, h: f64) -> f64 {
        let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt();
        d.max(h * (a.theta - b.theta).abs()) / (b.x * b.x + b.y * b.y + b.z * b.z).sqrt()
    }

    #[test]
    fn every_isa_matches_the_scalar_path() {
        let mut rng = SplitMix(2024);
        let tight = FkmOptions {
            tolerance: 1e-12,
            max_iterations: 50,
        };
        let (mut wide_theta, mut slow) = (0, 0);
        for round in 0..6 {
            let geometry = if round == 0 {
                crate::Geometry::par4_nominal()
            } else {
                perturbed(&mut rng)
            };
            let model = geometry.kinematics();
            let h = geometry.h;
            // 203 = 25 full groups and a partial one.
            let poses = workspace_poses(&model, &mut rng, 203);
            let scalar_q: Vec<Joints> = poses.iter().map(|p| model.ikm(p).unwrap()).collect();
            // Guesses 5 mm and 0.5 deg off, and every ninth far enough off to need more
            // iterations than the lane kernel runs, when the scalar FKM still converges from
            // there.
            let mut guesses = Vec::with_capacity(poses.len());
            for (k, (p, q)) in poses.iter().zip(&scalar_q).enumerate() {
                let d = [(); 3].map(|_| rng.uniform(-1.0, 1.0));
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
                let t = rng.uniform(-0.5, 0.5).to_radians();
                let at = |r: f64, t: f64| {
                    Pose::new(
                        p.x + r * d[0] / n,
                        p.y + r * d[1] / n,
                        p.z + r * d[2] / n,
                        p.theta + t,
                    )
                };
                let far = (k % 9 == 4)
                    .then(|| {
                        [300.0, 200.0, 150.0, 100.0]
                            .into_iter()
                            .map(|r| at(r, 20.0 * t))
                            .find(|g| {
                                model
                                    .fkm_with(q, g, &FkmOptions::default())
                                    .is_ok_and(|(_, iterations)| iterations > FKM_LANE_ITERATIONS)
                            })
                    })
                    .flatten();
                guesses.push(far.unwrap_or(at(5.0, t)));
            }
            let scalar_fkm: Vec<Pose> = scalar_q
                .iter()
                .zip(&guesses)
                .map(|(q, g)| model.fkm(q, g).unwrap())
                .collect();
            for &isa in Isa::supported() {
                let mut q = vec![Joints::default(); poses.len()];
                model.ikm_batch_on(isa, &poses, &mut q).unwrap();
                for (k, (b, s)) in q.iter().zip(&scalar_q).enumerate() {
                    // Angles: relative to 1 rad, tighter than 1e-12.
                    let err = max_abs_diff(&b.0, &s.0);
                    assert!(err <= 1e-13, "{isa:?} pose {k}: {b:?} vs {s:?}");
                }
                let mut found = vec![Pose::default(); poses.len()];
                model
                    .fkm_batch_on(isa, &scalar_q, &guesses, &mut found)
                    .unwrap();
                for k in 0..poses.len() {
                    let err = relative_pose_error(&found[k], &scalar_fkm[k], h);
                    assert!(err <= 1e-12, "{isa:?} reading {k}: {err:e}");
                    let (root, _) = model.fkm_with(&scalar_q[k], &guesses[k], &tight).unwrap();
                    let err = relative_pose_error(&found[k], &root, h);
                    assert!(err <= 1e-12, "{isa:?} reading {k} vs tight: {err:e}");
                }
            }
            // The hand-over paths were taken: wide theta, slow convergence.
            wide_theta += poses
                .iter()
                .filter(|p| p.theta.abs() > std::f64::consts::FRAC_PI_4)
                .count();
            slow += scalar_q
                .iter()
                .zip(&guesses)
                .filter(|(q, g)| {
                    let (_, iterations) = model.fkm_with(q, g, &FkmOptions::default()).unwrap();
                    iterations > FKM_LANE_ITERATIONS
                })
                .count();
        }
        eprintln!("wide theta {wide_theta}, slow {slow}");
        assert!(wide_theta > 0 && slow > 0, "{wide_theta} {slow}");
    }

    #[test]
    fn every_isa_reports_the_first_scalar_error() {
        let model = crate::Geometry::par4_nominal().kinematics();
        let mut rng = SplitMix(7);
        let mut poses = workspace_poses(&model, &mut rng, 21);
        let q: Vec<Joints> = poses.iter().map(|p| model.ikm(p).unwrap()).collect();
        for &isa in Isa::supported() {
            for bad in [0, 5, 8, 17, 20] {
                let saved = poses[bad];
                poses[bad] = Pose::new(0.0, -50.0, -2000.0, 0.0);
                let mut out = vec![Joints::default(); poses.len()];
                let err = model.ikm_batch_on(isa, &poses, &mut out).unwrap_err();
                let expected = ModelError::Batch {
                    index: bad,
                    source: Box::new(model.ikm(&poses[bad]).unwrap_err()),
                };
                assert_eq!(err, expected, "{isa:?}");
                for k in 0..bad {
                    let s = model.ikm(&poses[k]).unwrap();
                    assert!(max_abs_diff(&out[k].0, &s.0) <= 1e-13, "{isa:?} {k}");
                }
                poses[bad] = saved;

                // Arms straight up: the scalar FKM fails, and so must the batch, at `bad`,
                // even with a second failure after it.
                let mut readings = q.clone();
                readings[bad] = Joints::from_degrees([-170.0; 4]);
                readings[20] = Joints::from_degrees([-170.0; 4]);
                let mut found = vec![Pose::default(); poses.len()];
                let err = model
                    .fkm_batch_on(isa, &readings, &poses, &mut found)
                    .unwrap_err();
                let expected = ModelError::Batch {
                    index: bad,
                    source: Box::new(model.fkm(&readings[bad], &poses[bad]).unwrap_err()),
                };
                assert_eq!(err, expected, "{isa:?}");
                for k in 0..bad {
                    let s = model.fkm(&q[k], &poses[k]).unwrap();
                    let err = relative_pose_error(&found[k], &s, model.geometry().h);
                    assert!(err <= 1e-12, "{isa:?} {k}: {err:e}");
                }
            }
        }
    }

    #[test]
    fn theta_free_solve_is_the_scalar_solve() {
        let a = [
            [3.0, -1.0, 2.0, 0.0],
            [1.0, 4.0, -2.0, 0.0],
            [0.5, 2.0, 5.0, 7.0],
            [-1.0, 3.0, 1.0, -6.0],
        ];
        let b = [1.0, -2.0, 3.0, 0.5];
        let (x, regular) = solve4_theta_free_top(&a, b);
        let (expected, _) = crate::kinematics::solve4(a, b).unwrap();
        assert!(regular);
        assert_eq!(x, expected);
        let singular = [
            [1.0, 2.0, 3.0, 0.0],
            [2.0, 4.0, 6.0, 0.0],
            [0.0, 1.0, 0.0, 1.0],
            [1.0, 0.0, 1.0, 0.0],
        ];
        assert!(!solve4_theta_free_top(&singular, b).1);
        assert!(crate::kinematics::solve4(singular, b).is_err());
    }
}
