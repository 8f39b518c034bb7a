//! The standard normal distribution: Φ and Φ⁻¹, written out so that sweep values do not
//! depend on a platform's `libm`.
//!
//! * [`inv_cdf`] is Wichura's algorithm AS 241 (PPND16, Applied Statistics 37(3), 1988),
//!   relative accuracy about 1e-16 over (0, 1).
//! * [`cdf`] uses Marsaglia's series Φ(x) = ½ + φ(x)·(x + x³/3 + x⁵/(3·5) + …) for
//!   |x| ≤ 3 and the Laplace continued fraction of the Mills ratio for the tails, so the
//!   lower tail keeps its relative accuracy (Φ(−8) ≈ 6.2e−16 to about 1e−15 relative).

// The coefficients are AS 241's as published (more digits than an f64 holds).
#![allow(clippy::excessive_precision)]

const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Standard normal density φ(x).
pub fn pdf(x: f64) -> f64 {
    FRAC_1_SQRT_2PI * (-0.5 * x * x).exp()
}

/// Standard normal CDF Φ(x).
pub fn cdf(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x.abs() <= 3.0 {
        // Marsaglia (2004): all terms of the series share the sign of x, no cancellation.
        let x2 = x * x;
        let mut term = x;
        let mut sum = x;
        let mut i = 1.0;
        loop {
            i += 2.0;
            term *= x2 / i;
            let next = sum + term;
            if next == sum {
                break;
            }
            sum = next;
        }
        0.5 + sum * pdf(x)
    } else if x < 0.0 {
        lower_tail(-x)
    } else {
        1.0 - lower_tail(x)
    }
}

/// Φ(−z) for z > 3 by the continued fraction φ(z)/(z + 1/(z + 2/(z + 3/(z + …)))),
/// evaluated backwards from a fixed depth (ample for z > 3: it converges to machine
/// precision within about 60 terms there).
fn lower_tail(z: f64) -> f64 {
    let mut f = z;
    for n in (1..=120).rev() {
        f = z + n as f64 / f;
    }
    pdf(z) / f
}

/// Inverse standard normal CDF Φ⁻¹(p) (Wichura's AS 241). Returns −∞ at 0, +∞ at 1 and
/// NaN outside [0, 1].
pub fn inv_cdf(p: f64) -> f64 {
    if !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    if p == 0.0 {
        return f64::NEG_INFINITY;
    }
    if p == 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 8] = [
        3.387_132_872_796_366_608_0,
        1.331_416_678_917_843_774_5e2,
        1.971_590_950_306_551_442_7e3,
        1.373_169_376_550_946_112_5e4,
        4.592_195_393_154_987_145_7e4,
        6.726_577_092_700_870_085_3e4,
        3.343_057_558_358_812_810_5e4,
        2.509_080_928_730_122_672_7e3,
    ];
    const B: [f64; 8] = [
        1.0,
        4.231_333_070_160_091_125_2e1,
        6.871_870_074_920_579_083_0e2,
        5.394_196_021_424_751_107_7e3,
        2.121_379_430_158_659_586_7e4,
        3.930_789_580_009_271_061_0e4,
        2.872_908_573_572_194_267_4e4,
        5.226_495_278_852_854_561_0e3,
    ];
    const C: [f64; 8] = [
        1.423_437_110_749_683_577_34,
        4.630_337_846_156_545_295_90,
        5.769_497_221_460_691_405_50,
        3.647_848_324_763_204_605_04,
        1.270_458_252_452_368_382_58,
        2.417_807_251_774_506_117_70e-1,
        2.272_384_498_926_918_458_33e-2,
        7.745_450_142_783_414_076_40e-4,
    ];
    const D: [f64; 8] = [
        1.0,
        2.053_191_626_637_758_821_87,
        1.676_384_830_183_803_849_40,
        6.897_673_349_851_000_045_50e-1,
        1.481_039_764_274_800_745_90e-1,
        1.519_866_656_361_645_719_66e-2,
        5.475_938_084_995_344_946_00e-4,
        1.050_750_071_644_416_843_24e-9,
    ];
    const E: [f64; 8] = [
        6.657_904_643_501_103_777_20,
        5.463_784_911_164_114_369_90,
        1.784_826_539_917_291_335_80,
        2.965_605_718_285_048_912_30e-1,
        2.653_218_952_657_612_309_30e-2,
        1.242_660_947_388_078_438_60e-3,
        2.711_555_568_743_487_578_15e-5,
        2.010_334_399_292_288_132_65e-7,
    ];
    const F: [f64; 8] = [
        1.0,
        5.998_322_065_558_879_376_90e-1,
        1.369_298_809_227_358_053_10e-1,
        1.487_536_129_085_061_485_25e-2,
        7.868_691_311_456_132_591_00e-4,
        1.846_318_317_510_054_681_80e-5,
        1.421_511_758_316_445_888_70e-7,
        2.044_263_103_389_939_785_64e-15,
    ];
    fn horner(c: &[f64; 8], x: f64) -> f64 {
        c.iter().rev().fold(0.0, |acc, &ci| acc * x + ci)
    }
    let q = p - 0.5;
    if q.abs() <= 0.425 {
        let r = 0.180625 - q * q;
        return q * horner(&A, r) / horner(&B, r);
    }
    let r = if q < 0.0 { p } else { 1.0 - p };
    let r = (-r.ln()).sqrt();
    let x = if r <= 5.0 {
        let r = r - 1.6;
        horner(&C, r) / horner(&D, r)
    } else {
        let r = r - 5.0;
        horner(&E, r) / horner(&F, r)
    };
    if q < 0.0 {
        -x
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Quantiles computed with mpmath at 40 digits: √2·erfinv(2p − 1).
    #[test]
    fn inverse_matches_known_quantiles() {
        let cases = [
            (0.975, 1.959_963_984_540_054_235_5),
            (0.995, 2.575_829_303_548_900_761),
            (0.9, 1.281_551_565_544_600_467),
            (0.99, 2.326_347_874_040_841_100_9),
            (0.999, 3.090_232_306_167_813_541_5),
            (0.5, 0.0),
            (0.3, -0.524_400_512_708_040_784_04),
            (0.05, -1.644_853_626_951_472_714_9),
            (0.01, -2.326_347_874_040_841_100_9),
            (1e-5, -4.264_890_793_922_824_628_5),
            (1e-10, -6.361_340_902_404_056_204_7),
            (1e-20, -9.262_340_089_798_407_573_7),
        ];
        for (p, z) in cases {
            let got = inv_cdf(p);
            assert!((got - z).abs() <= 1e-9, "Φ⁻¹({p}) = {got}, expected {z}");
            assert!(
                (got - z).abs() <= 1e-14 * z.abs().max(1.0),
                "Φ⁻¹({p}) = {got}, expected {z} (full precision)"
            );
        }
        assert_eq!(inv_cdf(0.0), f64::NEG_INFINITY);
        assert_eq!(inv_cdf(1.0), f64::INFINITY);
        assert!(inv_cdf(1.5).is_nan());
    }

    /// Φ computed with mpmath `ncdf` at 40 digits.
    #[test]
    fn cdf_matches_known_values() {
        let cases = [
            (-1.0, 0.158_655_253_931_457_051_41),
            (-2.0, 0.022_750_131_948_179_207_2),
            (-3.0, 0.001_349_898_031_630_094_526_7),
            (-3.5, 0.000_232_629_079_035_525_036_35),
            (-5.0, 2.866_515_718_791_939_116_7e-7),
            (-8.0, 6.220_960_574_271_784_123_5e-16),
            (-20.0, 2.753_624_118_606_233_695_1e-89),
            (0.5, 0.691_462_461_274_013_103_64),
            (1.96, 0.975_002_104_851_779_563_79),
            (2.9, 0.998_134_186_699_615_961_52),
        ];
        for (x, want) in cases {
            let got = cdf(x);
            assert!(
                ((got - want) / want).abs() <= 1e-13,
                "Φ({x}) = {got:e}, expected {want:e}"
            );
        }
    }

    #[test]
    fn cdf_and_inverse_round_trip() {
        for i in 1..1000 {
            let p = i as f64 / 1000.0;
            assert!((cdf(inv_cdf(p)) - p).abs() < 1e-15, "p = {p}");
        }
    }
}
