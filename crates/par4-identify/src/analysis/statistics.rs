//! The F distribution's upper tail, for the test of a residual reduction between nested
//! models (`pipeline/model_selection.rs`): P(F(d1, d2) > f) through the regularised incomplete
//! beta function, I_x(d2/2, d1/2) at x = d2 / (d2 + d1 f).

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, 9 terms: about 1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const COEFFICIENTS: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Gamma(x) Gamma(1 - x) = pi / sin(pi x).
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut sum = COEFFICIENTS[0];
    for (k, c) in COEFFICIENTS.iter().enumerate().skip(1) {
        sum += c / (x + k as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

/// The continued fraction of the incomplete beta function (modified Lentz), valid for
/// x < (a + 1) / (a + b + 2).
fn beta_continued_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let step = d * c;
        h *= step;
        if (step - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function I_x(a, b), for a, b > 0 and x in [0, 1].
pub(crate) fn regularized_incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_continued_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_continued_fraction(b, a, 1.0 - x) / b
    }
}

/// P(F > f) for F of Fisher's distribution with (d1, d2) degrees of freedom; 1 for f <= 0.
pub fn f_distribution_upper_tail(f: f64, d1: f64, d2: f64) -> f64 {
    if !(f > 0.0) {
        return 1.0;
    }
    regularized_incomplete_beta(0.5 * d2, 0.5 * d1, d2 / (d2 + d1 * f))
}

/// P(X > x) for X of the chi-square distribution with `d` degrees of freedom: the
/// regularised upper incomplete gamma function Q(d/2, x/2) (series below a + 1, continued
/// fraction above); 1 for x <= 0.
pub fn chi_square_upper_tail(x: f64, d: f64) -> f64 {
    if !(x > 0.0) {
        return 1.0;
    }
    let (a, x) = (0.5 * d, 0.5 * x);
    let front = (-x + a * x.ln() - ln_gamma(a)).exp();
    if x < a + 1.0 {
        let (mut term, mut sum, mut ap) = (1.0 / a, 1.0 / a, a);
        for _ in 0..1000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        1.0 - sum * front
    } else {
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let step = d * c;
            h *= step;
            if (step - 1.0).abs() < 1e-16 {
                break;
            }
        }
        front * h
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn chi_square_tails_with_closed_forms() {
        // d = 2: exp(-x/2); d = 4: exp(-x/2) (1 + x/2).
        for x in [0.01_f64, 0.5, 1.0, 2.9, 3.1, 9.21, 20.0, 60.0] {
            let two = (-0.5 * x).exp();
            let four = (-0.5 * x).exp() * (1.0 + 0.5 * x);
            let (a, b) = (
                super::chi_square_upper_tail(x, 2.0),
                super::chi_square_upper_tail(x, 4.0),
            );
            assert!(
                (a - two).abs() <= 1e-12 * two.max(1e-3),
                "d 2, x {x}: {a} vs {two}"
            );
            assert!(
                (b - four).abs() <= 1e-12 * four.max(1e-3),
                "d 4, x {x}: {b} vs {four}"
            );
        }
        assert_eq!(super::chi_square_upper_tail(0.0, 2.0), 1.0);
    }

    use super::*;

    #[test]
    fn two_numerator_degrees_have_the_closed_form() {
        // P(F(2, d2) > f) = (1 + 2 f / d2)^(-d2 / 2). ln Gamma of large arguments loses a few
        // digits (2.4e-12 relative at d2 = 7000), far below what a p-value needs.
        for d2 in [3.0_f64, 10.0, 57.0, 118.0, 7000.0] {
            for f in [0.01, 0.5, 1.0, 3.0, 4.8, 10.0, 40.0] {
                let exact = (1.0 + 2.0 * f / d2).powf(-0.5 * d2);
                let found = f_distribution_upper_tail(f, 2.0, d2);
                assert!(
                    (found - exact).abs() <= 1e-10 * exact.max(1e-3),
                    "F(2, {d2}) > {f}: {found} vs {exact}"
                );
            }
        }
    }

    #[test]
    fn the_tail_is_the_integral_of_the_density() {
        // Simpson's rule on the F density from f to a far upper limit, after the substitution
        // t = ln(x) that makes the tail short.
        let density = |x: f64, d1: f64, d2: f64| {
            let ln_b = ln_gamma(0.5 * d1) + ln_gamma(0.5 * d2) - ln_gamma(0.5 * (d1 + d2));
            (0.5 * d1 * (d1 / d2).ln() + (0.5 * d1 - 1.0) * x.ln()
                - 0.5 * (d1 + d2) * (1.0 + d1 * x / d2).ln()
                - ln_b)
                .exp()
        };
        for (f, d1, d2) in [
            (4.0, 4.0, 30.0),
            (1.3, 10.0, 60.0),
            (2.5, 3.0, 500.0),
            (0.7, 5.0, 7.0),
        ] {
            let (lo, hi, n) = (f64::ln(f), f64::ln(1e6), 20_000);
            let step = (hi - lo) / n as f64;
            let g = |t: f64| density(t.exp(), d1, d2) * t.exp();
            let mut sum = g(lo) + g(hi);
            for k in 1..n {
                sum += g(lo + k as f64 * step) * if k % 2 == 1 { 4.0 } else { 2.0 };
            }
            let integral = sum * step / 3.0;
            let found = f_distribution_upper_tail(f, d1, d2);
            assert!(
                (found - integral).abs() < 1e-9,
                "F({d1}, {d2}) > {f}: {found} vs {integral}"
            );
        }
        assert_eq!(f_distribution_upper_tail(0.0, 2.0, 10.0), 1.0);
        assert!((regularized_incomplete_beta(1.0, 1.0, 0.3) - 0.3).abs() < 1e-14);
    }
}
