#![allow(clippy::needless_range_loop)]

mod common;

use common::{plan, shuttle, unit_spec};
use disperse_sweeps::sampler::{sobol_directions, sobol_point, Permutation};
use disperse_sweeps::{Shard, Spec};
use rand_chacha::ChaCha20Rng;
use rand_core::{RngCore, SeedableRng};

const RANDOM: [&str; 3] = ["monte-carlo", "lhs", "sobol"];

#[test]
fn every_sampler_is_reproducible_and_seeded() {
    for s in RANDOM {
        let a = plan(&unit_spec(s, 7, 1000, 5));
        let b = plan(&unit_spec(s, 7, 1000, 5));
        let c = plan(&unit_spec(s, 8, 1000, 5));
        let mut differs = false;
        for k in 0..1000 {
            let va = a.values(k);
            assert_eq!(va, b.values(k), "{s}: case {k} not reproducible");
            assert!(va.iter().all(|&u| u > 0.0 && u < 1.0), "{s}: {va:?}");
            differs |= va != c.values(k);
        }
        // The Sobol sequence is unscrambled: the seed is documented as unused.
        assert_eq!(differs, s != "sobol", "{s}: seed dependence");
    }
}

#[test]
fn case_777_is_independent_of_the_cases_before_it() {
    for s in RANDOM {
        let spec = unit_spec(s, 3, 2000, 4);
        let direct = plan(&spec).values(777);
        let p = plan(&spec);
        let mut seq = Vec::new();
        for k in 0..=777 {
            seq = p.values(k);
        }
        assert_eq!(direct, seq, "{s}");
        // Monte Carlo and Sobol case k does not depend on the number of cases either.
        if s != "lhs" {
            assert_eq!(plan(&unit_spec(s, 3, 778, 4)).values(777), direct, "{s}");
        }
    }
}

#[test]
fn monte_carlo_is_uniform() {
    let p = plan(&unit_spec("monte-carlo", 11, 20_000, 3));
    let n = p.cases();
    let mut mean = [0.0; 3];
    let mut bins = [[0u32; 10]; 3];
    for k in 0..n {
        for (d, u) in p.values(k).into_iter().enumerate() {
            mean[d] += u / n as f64;
            bins[d][(u * 10.0) as usize] += 1;
        }
    }
    for d in 0..3 {
        // σ of the mean is 1/√(12n) ≈ 0.002; 5σ.
        assert!((mean[d] - 0.5).abs() < 0.01, "{mean:?}");
        for b in bins[d] {
            // 2000 expected, σ ≈ 42.
            assert!((b as i64 - 2000).abs() < 250, "{bins:?}");
        }
    }
}

#[test]
fn lhs_hits_each_stratum_once() {
    let n = 997;
    let p = plan(&unit_spec("lhs", 5, n, 6));
    let mut hit = vec![vec![0u32; n as usize]; 6];
    for k in 0..n {
        for (d, u) in p.values(k).into_iter().enumerate() {
            hit[d][(u * n as f64) as usize] += 1;
        }
    }
    for d in 0..6 {
        assert!(hit[d].iter().all(|&h| h == 1), "dimension {d}");
    }
}

fn table(p: &Permutation, n: u64) -> Vec<u64> {
    (0..n).map(|k| p.at(k)).collect()
}

/// The LHS permutation written out from `sweeps/SPEC.md` alone: the round keys from the
/// ChaCha20 key `seed ‖ 1 ‖ 0 ‖ 0` at stream d, eight Feistel rounds on 2h-bit words with the
/// SplitMix64 output function, cycle walking into 0..n.
fn reference_permutation(seed: u64, d: u64, n: u64) -> Vec<u64> {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&1u64.to_le_bytes());
    let mut rng = ChaCha20Rng::from_seed(key);
    rng.set_stream(d);
    let keys: Vec<u64> = (0..8).map(|_| rng.next_u64()).collect();
    let mut h = 1;
    while 4u128.pow(h) < n as u128 {
        h += 1;
    }
    let f = |x: u64| {
        let m = (1u64 << h) - 1;
        let (mut l, mut r) = (x >> h, x & m);
        for &k in &keys {
            let mut z = r ^ k;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
            z ^= z >> 31;
            let next = l ^ (z & m);
            l = r;
            r = next;
        }
        (l << h) | r
    };
    (0..n)
        .map(|k| {
            let mut x = f(k);
            while x >= n {
                x = f(x);
            }
            x
        })
        .collect()
}

#[test]
fn lhs_permutations_are_bijections_equal_to_the_documented_network() {
    let mut sizes: Vec<u64> = (1..=70).collect();
    for b in [7u32, 10, 13, 16] {
        sizes.extend([(1u64 << b) - 1, 1 << b, (1 << b) + 1]);
    }
    sizes.extend([997, 1000, 100_000]);
    for &n in &sizes {
        for d in 0..3 {
            let got = table(&Permutation::new(11, d, n), n);
            let mut sorted = got.clone();
            sorted.sort_unstable();
            assert!(
                sorted.iter().copied().eq(0..n),
                "n = {n}, d = {d}: not a bijection"
            );
            if n <= 1000 || d == 0 {
                assert_eq!(got, reference_permutation(11, d, n), "n = {n}, d = {d}");
            }
        }
    }
    // Different dimensions and seeds give different permutations.
    let p = |seed, d| table(&Permutation::new(seed, d, 100), 100);
    assert_ne!(p(5, 0), p(5, 1));
    assert_ne!(p(5, 0), p(6, 0));
    // The largest domains: 2h = 64 bits.
    let big = Permutation::new(3, 0, u64::MAX);
    let x = big.at(u64::MAX - 1);
    assert!(x < u64::MAX && x != big.at(0));
}

/// Spearman's ρ of two equal-length rank sequences (each a permutation of 0..n).
fn rank_correlation(a: &[u64], b: &[u64]) -> f64 {
    let n = a.len() as f64;
    let d2: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum();
    1.0 - 6.0 * d2 / (n * (n * n - 1.0))
}

#[test]
fn lhs_permutations_look_random() {
    // Under independence ρ has standard deviation 1/√(n − 1): 5σ bounds. A network with too
    // few rounds, or keys shared between dimensions, fails them (measured at n = 1000: one
    // round gives ρ = 0.87 between π(k) and π(k + 1), two give ρ = 0.18 between dimensions).
    for n in [1000u64, 4096, 5000] {
        let bound = 5.0 / ((n - 1) as f64).sqrt();
        let identity: Vec<u64> = (0..n).collect();
        let dims: Vec<Vec<u64>> = (0..4)
            .map(|d| table(&Permutation::new(9, d, n), n))
            .collect();
        for (d, p) in dims.iter().enumerate() {
            let r = rank_correlation(&identity, p);
            assert!(r.abs() < bound, "n = {n}: π_{d} against k: ρ = {r}");
            // Successive cases land in unrelated strata.
            let r = rank_correlation(&p[..p.len() - 1], &p[1..]);
            assert!(
                r.abs() < bound,
                "n = {n}: π_{d}(k) against π_{d}(k + 1): ρ = {r}"
            );
            // Fixed points: Poisson(1) for a random permutation; P(≥ 8) ≈ 1e-5.
            let fixed = p
                .iter()
                .enumerate()
                .filter(|(k, &x)| *k as u64 == x)
                .count();
            assert!(fixed < 8, "n = {n}: π_{d} has {fixed} fixed points");
            for (e, q) in dims.iter().enumerate().skip(d + 1) {
                let r = rank_correlation(p, q);
                assert!(r.abs() < bound, "n = {n}: π_{d} against π_{e}: ρ = {r}");
            }
        }
    }
}

/// An independent Sobol generator from the Joe–Kuo table lines (Bratley–Fox, Gray code,
/// 32 bits), as in Joe and Kuo's reference `sobol.cc`.
fn reference_sobol(n: usize) -> Vec<[f64; 5]> {
    // (s, a, m) for d = 2..5 from new-joe-kuo-6.21201.
    let table: [(usize, u32, &[u32]); 4] = [
        (1, 0, &[1]),
        (2, 1, &[1, 3]),
        (3, 1, &[1, 3, 1]),
        (3, 2, &[1, 1, 1]),
    ];
    const L: usize = 32;
    let mut v = vec![[0u32; L + 1]; 5];
    for i in 1..=L {
        v[0][i] = 1 << (32 - i);
    }
    for (d, (s, a, m)) in table.iter().enumerate() {
        let vd = &mut v[d + 1];
        for i in 1..=*s {
            vd[i] = m[i - 1] << (32 - i);
        }
        for i in s + 1..=L {
            vd[i] = vd[i - s] ^ (vd[i - s] >> s);
            for k in 1..*s {
                vd[i] ^= ((a >> (s - 1 - k)) & 1) * vd[i - k];
            }
        }
    }
    let mut x = [0u32; 5];
    let mut out = Vec::new();
    for i in 1..=n {
        // c = 1-based index of the rightmost zero bit of i − 1.
        let c = (!(i - 1)).trailing_zeros() as usize + 1;
        for d in 0..5 {
            x[d] ^= v[d][c];
        }
        out.push(x.map(|xi| xi as f64 / 4_294_967_296.0));
    }
    out
}

#[test]
fn sobol_matches_joe_kuo() {
    // Known first points (after the skipped all-zero point).
    let d1 = [0.5, 0.75, 0.25, 0.375, 0.875, 0.625, 0.125];
    let d2 = [0.5, 0.25, 0.75, 0.375, 0.875, 0.125, 0.625];
    let d3 = [0.5, 0.25, 0.75, 0.625, 0.125, 0.875, 0.375];
    let p = plan(&unit_spec("sobol", 0, 4096, 5));
    for k in 0..7 {
        let v = p.values(k as u64);
        assert_eq!((v[0], v[1], v[2]), (d1[k], d2[k], d3[k]), "point {}", k + 1);
    }
    let reference = reference_sobol(4096);
    for (k, want) in reference.iter().enumerate() {
        let got = p.values(k as u64);
        for d in 0..5 {
            // 32-bit reference vs 53-bit sequence: equal to 2^-32.
            assert!(
                (got[d] - want[d]).abs() < 2.4e-10,
                "point {} dim {d}",
                k + 1
            );
        }
    }
}

#[test]
fn sobol_direct_points_equal_the_crate_iterator() {
    let dims = 12;
    let dirs = sobol_directions(dims);
    let it = sobol::Sobol::<f64>::new(dims, &sobol::params::JoeKuoD6::minimal());
    for (i, want) in it.take(3000).enumerate() {
        assert_eq!(sobol_point(&dirs, i as u64), want, "point {i}");
    }
}

#[test]
fn grid_counts_and_order() {
    let text = r#"
[sweep]
name = "g"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }
steps = 3

[[param]]
path = "sensors.gyro.delay_s"
values = [0.01, 0.02]

[[param]]
path = "aero.cn_beta_per_deg"
scale = { from = 0.5, to = 1.5 }
steps = 5
"#;
    let spec = Spec::parse("g.toml", text).unwrap();
    assert_eq!(spec.cases, 3 * 2 * 5);
    let v = shuttle();
    let nom = disperse_sweeps::nominal(&v, "aero.cn_beta_per_deg").unwrap();
    let p = spec.resolve(&v).unwrap();
    let mut k = 0;
    for q in [2.0, 6.0, 10.0] {
        for d in [0.01, 0.02] {
            for s in [0.5, 0.75, 1.0, 1.25, 1.5] {
                let got = p.values(k);
                assert_eq!(got[0], q, "case {k}");
                assert_eq!(got[1], d, "case {k}");
                assert!((got[2] - s * nom).abs() <= 1e-15 * nom.abs(), "case {k}");
                k += 1;
            }
        }
    }
    assert_eq!(k, p.cases());
}

#[test]
fn shards_partition_the_cases() {
    let total = 1001;
    for n in [1u64, 2, 3, 7, 16, 2000] {
        let mut seen = vec![0u32; total as usize];
        let mut count = 0;
        for i in 0..n {
            let s = Shard::new(i, n).unwrap();
            let cases: Vec<u64> = s.cases(total).collect();
            assert_eq!(cases.len() as u64, s.len(total));
            for k in cases {
                assert!(s.contains(k));
                seen[k as usize] += 1;
                count += 1;
            }
        }
        assert_eq!(count, total);
        assert!(seen.iter().all(|&c| c == 1), "N = {n}");
    }
}

#[test]
fn shard_parsing() {
    let s: Shard = "2/8".parse().unwrap();
    assert_eq!((s.index, s.count), (2, 8));
    assert_eq!(s.to_string(), "2/8");
    assert_eq!(" 0 / 1 ".parse::<Shard>().unwrap(), Shard::ALL);
    for (bad, msg) in [
        ("3", "expected `i/N`"),
        ("8/8", "must be in 0..8"),
        ("1/0", "at least 1"),
        ("a/4", "shard index `a`"),
        ("1/-4", "shard count `-4`"),
        ("", "expected `i/N`"),
    ] {
        let e = bad.parse::<Shard>().unwrap_err();
        assert!(e.to_string().contains(msg), "{bad}: {e}");
    }
}

#[test]
fn values_and_normal_mapping() {
    let text = r#"
[sweep]
name = "m"
vehicle = "builtin:shuttle-entry"
sampler = "monte-carlo"
seed = 4
cases = 20000

[[param]]
path = "sensors.accelerometer.delay_s"
values = [0.02, 0.04, 0.08]

[[param]]
path = "flex.mode[1].frequency_rad_s"
normal = { mean_scale = 1.0, sigma_scale = 0.05, truncate_sigma = 2 }

[[param]]
path = "flight.qbar_psf"
normal = { mean = 5.0, sigma = 0.5 }
"#;
    let spec = Spec::parse("m.toml", text).unwrap();
    let v = shuttle();
    let p = spec.resolve(&v).unwrap();
    let f1 = v.flex.modes[0].frequency_rad_s;
    let (mut counts, mut inside_1sigma, mut sum, mut sum2) = ([0u32; 3], 0u32, 0.0, 0.0);
    let n = p.cases();
    for k in 0..n {
        let x = p.values(k);
        counts[[0.02, 0.04, 0.08].iter().position(|&c| c == x[0]).unwrap()] += 1;
        let z = (x[1] - f1) / (0.05 * f1);
        assert!(z.abs() <= 2.0 + 1e-12, "truncated at 2σ: {z}");
        inside_1sigma += u32::from(z.abs() <= 1.0);
        sum += x[2];
        sum2 += x[2] * x[2];
    }
    for c in counts {
        assert!((c as f64 / n as f64 - 1.0 / 3.0).abs() < 0.02, "{counts:?}");
    }
    // P(|Z| ≤ 1 | |Z| ≤ 2) = 0.682689492 / 0.954499736 = 0.715232.
    let frac = inside_1sigma as f64 / n as f64;
    assert!((frac - 0.715_232).abs() < 0.015, "{frac}");
    let mean = sum / n as f64;
    let sd = (sum2 / n as f64 - mean * mean).sqrt();
    assert!(
        (mean - 5.0).abs() < 0.02 && (sd - 0.5).abs() < 0.02,
        "{mean} {sd}"
    );
    // The case vehicle carries the values.
    let x = p.values(5);
    let case = p.vehicle(5);
    assert_eq!(case.sensors.accelerometer.delay_s, x[0]);
    assert_eq!(case.flex.modes[0].frequency_rad_s, x[1]);
    assert_eq!(case.flight.qbar_psf, x[2]);
}

#[test]
fn truncated_normal_exact_mapping() {
    // u maps into [Φ(−t), Φ(t)]: the smallest and largest unit samples land just inside ±t.
    use disperse_sweeps::normal::{cdf, inv_cdf};
    use disperse_sweeps::{Coord, Dist, Moments};
    let d = Dist::Normal {
        moments: Moments::Absolute {
            mean: 10.0,
            sigma: 2.0,
        },
        truncate_sigma: Some(3.0),
    };
    assert!((d.value(Coord::Unit(1e-15), 0.0) - (10.0 - 6.0)).abs() < 1e-9);
    assert!((d.value(Coord::Unit(1.0 - 1e-15), 0.0) - (10.0 + 6.0)).abs() < 1e-9);
    assert!((d.value(Coord::Unit(0.5), 0.0) - 10.0).abs() < 1e-12);
    let lo = cdf(-3.0);
    let u = 0.3;
    let want = 10.0 + 2.0 * inv_cdf(lo + u * (1.0 - 2.0 * lo));
    assert!((d.value(Coord::Unit(u), 0.0) - want).abs() < 1e-12);
}

#[test]
fn documented_stream_derivation() {
    // Case stream: key = seed LE ‖ 0u64 ‖ 0 ‖ 0, stream k; u = (x >> 11 + ½)·2⁻⁵³.
    let seed = 0x0123_4567_89ab_cdefu64;
    let spec = unit_spec("monte-carlo", seed, 1000, 3);
    let p = plan(&spec);
    for k in [0u64, 1, 777, 999] {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        let mut rng = ChaCha20Rng::from_seed(key);
        rng.set_stream(k);
        let want: Vec<f64> = (0..3)
            .map(|_| ((rng.next_u64() >> 11) as f64 + 0.5) / 9_007_199_254_740_992.0)
            .collect();
        assert_eq!(p.values(k), want, "case {k}");
    }
}

/// Regression pin of the stability contract (sampler version 2): these numbers change only
/// with `SAMPLER_VERSION`.
#[test]
fn pinned_values() {
    let mc = plan(&unit_spec("monte-carlo", 1, 10, 2));
    let lhs = plan(&unit_spec("lhs", 1, 10, 2));
    assert_eq!(mc.values(0), [0.5744922686099401, 0.5209116631379509]);
    assert_eq!(mc.values(9), [0.8662797682756367, 0.2644678161200669]);
    let pi = table(&Permutation::new(1, 0, 10), 10);
    assert_eq!(pi, [9, 0, 6, 3, 4, 8, 2, 5, 1, 7]);
    // LHS case k: (π_d(k) + the Monte Carlo draw of case k)/n.
    assert_eq!(lhs.values(0), [0.9574492268609941, 0.752091166313795]);
    assert_eq!(lhs.values(9), [0.7866279768275637, 0.3264467816120067]);
    assert_eq!(lhs.values(0)[0], (pi[0] as f64 + mc.values(0)[0]) / 10.0);
}
