//! Case index → parameter values, as a pure function of (spec, k).
//!
//! The exact algorithms are a stability contract (documented in `sweeps/SPEC.md`): a
//! sweep re-run, resumed or sharded with the same spec produces bit-identical cases.
//!
//! * **grid**: full factorial in mixed radix; the *first* `[[param]]` varies slowest and
//!   the last fastest: level index of parameter d is ⌊k / Π_{e>d} L_e⌋ mod L_d.
//! * **monte-carlo**: case k draws one `u64` per parameter, in parameter order, from the
//!   ChaCha20 stream `case_stream(seed, k)` (see [`case_stream`]); each draw x becomes
//!   u = (⌊x / 2¹¹⌋ + ½)·2⁻⁵³ ∈ (0, 1).
//! * **lhs**: for each parameter d a keyed permutation π_d of the `cases` strata, a Feistel
//!   network with cycle walking whose round keys come from the ChaCha20 stream
//!   `lhs_stream(seed, d)` ([`Permutation`]): constant memory and O(1) per case, whatever the
//!   number of cases; case k takes u_d = (π_d(k) + w_d)/n with w_d the d-th unit draw of
//!   `case_stream(seed, k)` (the same draws Monte Carlo would use).
//! * **sobol**: the unscrambled Sobol sequence with the Joe–Kuo `new-joe-kuo-6` direction
//!   numbers at 53 bits, in Gray-code order (the order of Joe and Kuo's reference program),
//!   **skipping the all-zero first point**: case k is point k + 1 = 0.5, 0.75, 0.25, … in the
//!   first dimension. The seed is not used.
//!
//! Unit samples map to values through [`Dist`]: ranges and scales linearly, `values` by
//! ⌊u·len⌋, normals by Φ⁻¹ (truncated ones by mapping u into [Φ(−t), Φ(t)]).

use disperse_engine::input::InputError;
use disperse_engine::vehicle::Vehicle;
use rand_chacha::ChaCha20Rng;
use rand_core::{RngCore, SeedableRng};

use crate::normal;
use crate::params::Resolved;
use crate::spec::{Dist, Moments, SamplerKind, Spec};

/// Domain tags in the ChaCha20 key: per-case draws and per-dimension LHS permutations.
const DOMAIN_CASE: u64 = 0;
const DOMAIN_LHS: u64 = 1;

fn stream(seed: u64, domain: u64, stream: u64) -> ChaCha20Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&domain.to_le_bytes());
    let mut rng = ChaCha20Rng::from_seed(key);
    rng.set_stream(stream);
    rng
}

/// The per-case stream: ChaCha20 with the 256-bit key `seed (u64 LE) ‖ 0u64 ‖ 0 ‖ 0`,
/// stream number (nonce) k, from word 0. Draws are `RngCore::next_u64` of `rand_chacha`
/// 0.9 (two consecutive 32-bit keystream words, the first as the low half).
pub fn case_stream(seed: u64, k: u64) -> ChaCha20Rng {
    stream(seed, DOMAIN_CASE, k)
}

/// The LHS permutation stream of dimension d: ChaCha20 with key `seed ‖ 1u64 ‖ 0 ‖ 0`,
/// stream number d.
pub fn lhs_stream(seed: u64, dim: u64) -> ChaCha20Rng {
    stream(seed, DOMAIN_LHS, dim)
}

/// A `u64` draw as a unit sample in the open interval (0, 1): (⌊x/2¹¹⌋ + ½)·2⁻⁵³.
pub fn unit(x: u64) -> f64 {
    ((x >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

/// Version of these contracts, recorded in every manifest: a run is resumed only by the
/// version that started it. 1: LHS by Fisher–Yates (a `u32` table per parameter);
/// 2: LHS by the Feistel [`Permutation`].
pub const SAMPLER_VERSION: u32 = 2;

/// Rounds of the LHS Feistel network (Luby and Rackoff: four rounds of a pseudo-random round
/// function make a strong pseudo-random permutation; eight leave a margin for the simple
/// round function used here).
const LHS_ROUNDS: usize = 8;

/// The LHS permutation π of the n strata of one parameter: a balanced Feistel network on
/// 2h-bit words (h ≥ 1 the smallest with 4ʰ ≥ n), restricted to 0..n by cycle walking
/// (π(k) is the first value of F(k), F(F(k)), … below n; since F is a bijection of the
/// 2h-bit words, π is one of 0..n). Each round maps (L, R) to (R, L ⊕ (mix(R ⊕ key_r) mod 2ʰ))
/// with x = L·2ʰ + R, `mix` the SplitMix64 finaliser and key_0 … key_7 the first eight `u64`
/// draws of [`lhs_stream`]. Holds ten words (n, h and the keys) instead of n, and costs fewer
/// than four network evaluations per case on average (4ʰ < 4n).
#[derive(Debug, Clone)]
pub struct Permutation {
    n: u64,
    half_bits: u32,
    keys: [u64; LHS_ROUNDS],
}

/// The SplitMix64 output function (Steele, Lea and Flood 2014).
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Permutation {
    /// The permutation of n ≥ 1 strata of dimension `dim`.
    pub fn new(seed: u64, dim: u64, n: u64) -> Permutation {
        assert!(n > 0, "a permutation of no strata");
        let mut rng = lhs_stream(seed, dim);
        let keys = std::array::from_fn(|_| rng.next_u64());
        // Bits of n − 1 (at least 1), split into two halves of h bits each.
        let bits = (u64::BITS - (n - 1).leading_zeros()).max(1);
        Permutation {
            n,
            half_bits: bits.div_ceil(2),
            keys,
        }
    }

    /// One pass of the network over the 2h-bit words.
    fn network(&self, x: u64) -> u64 {
        let h = self.half_bits;
        let mask = (1u64 << h) - 1;
        let (mut l, mut r) = (x >> h, x & mask);
        for key in self.keys {
            (l, r) = (r, l ^ (mix(r ^ key) & mask));
        }
        (l << h) | r
    }

    /// π(k), for k < n.
    pub fn at(&self, k: u64) -> u64 {
        assert!(k < self.n, "stratum {k} of {}", self.n);
        let mut x = self.network(k);
        while x >= self.n {
            x = self.network(x);
        }
        x
    }
}

/// Where case k lies along one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Coord {
    /// Grid level index (0-based).
    Level(usize),
    /// Unit sample in (0, 1).
    Unit(f64),
}

/// The unit-cube side of a sweep: case k → one [`Coord`] per parameter.
#[derive(Debug, Clone)]
pub struct Sampler {
    kind: SamplerKind,
    seed: u64,
    cases: u64,
    levels: Vec<usize>,
    lhs: Vec<Permutation>,
    sobol: Vec<Vec<u64>>,
}

impl Sampler {
    /// Precomputes what the sampler needs (LHS round keys, Sobol direction numbers).
    pub fn new(spec: &Spec) -> Sampler {
        let dims = spec.params.len();
        let levels = spec
            .params
            .iter()
            .map(|p| p.dist.levels().unwrap_or(0))
            .collect();
        let lhs = if spec.sampler == SamplerKind::Lhs {
            (0..dims)
                .map(|d| Permutation::new(spec.seed, d as u64, spec.cases))
                .collect()
        } else {
            Vec::new()
        };
        let sobol = if spec.sampler == SamplerKind::Sobol {
            sobol_directions(dims)
        } else {
            Vec::new()
        };
        Sampler {
            kind: spec.sampler,
            seed: spec.seed,
            cases: spec.cases,
            levels,
            lhs,
            sobol,
        }
    }

    /// Number of cases.
    pub fn cases(&self) -> u64 {
        self.cases
    }

    /// The coordinates of case k (< [`cases`](Self::cases); panics otherwise).
    pub fn coords(&self, k: u64) -> Vec<Coord> {
        assert!(
            k < self.cases,
            "case {k} out of range: the sweep has {} cases",
            self.cases
        );
        let dims = self.levels.len();
        match self.kind {
            SamplerKind::Grid => {
                let mut out = vec![Coord::Level(0); dims];
                let mut rest = k;
                for d in (0..dims).rev() {
                    let l = self.levels[d] as u64;
                    out[d] = Coord::Level((rest % l) as usize);
                    rest /= l;
                }
                out
            }
            SamplerKind::MonteCarlo => {
                let mut rng = case_stream(self.seed, k);
                (0..dims)
                    .map(|_| Coord::Unit(unit(rng.next_u64())))
                    .collect()
            }
            SamplerKind::Lhs => {
                let mut rng = case_stream(self.seed, k);
                let n = self.cases as f64;
                self.lhs
                    .iter()
                    .map(|perm| {
                        let w = unit(rng.next_u64());
                        Coord::Unit((perm.at(k) as f64 + w) / n)
                    })
                    .collect()
            }
            SamplerKind::Sobol => sobol_point(&self.sobol, k + 1)
                .into_iter()
                .map(Coord::Unit)
                .collect(),
        }
    }
}

/// Joe–Kuo direction numbers (53-bit, left-aligned in a u64) for `dims` dimensions.
pub fn sobol_directions(dims: usize) -> Vec<Vec<u64>> {
    use sobol::params::JoeKuoD6;
    let params = if dims <= 100 {
        JoeKuoD6::minimal()
    } else if dims <= 1000 {
        JoeKuoD6::standard()
    } else {
        JoeKuoD6::extended()
    };
    sobol::Sobol::<f64>::init_direction_vals::<u32>(dims, 53, &params)
}

/// Point `index` of the Sobol sequence in Gray-code order (index 0 is the all-zero point):
/// x_d = ⊕ { v_{d,j} : bit j of g set }, g = index ⊕ (index ≫ 1), rendered as x/2⁶⁴.
pub fn sobol_point(directions: &[Vec<u64>], index: u64) -> Vec<f64> {
    let g = index ^ (index >> 1);
    directions
        .iter()
        .map(|v| {
            let mut x = 0u64;
            let mut bits = g;
            let mut j = 0;
            while bits != 0 {
                if bits & 1 == 1 {
                    x ^= v[j];
                }
                bits >>= 1;
                j += 1;
            }
            x as f64 / 18_446_744_073_709_551_616.0
        })
        .collect()
}

impl Dist {
    /// The value at `c` for a parameter whose nominal value is `nominal`.
    pub fn value(&self, c: Coord, nominal: f64) -> f64 {
        let lin = |from: f64, to: f64, steps: &Option<usize>| match c {
            Coord::Level(i) => {
                let n = steps.expect("grid parameters have steps");
                if i + 1 == n {
                    to
                } else {
                    from + (to - from) * (i as f64 / (n - 1) as f64)
                }
            }
            Coord::Unit(u) => from + u * (to - from),
        };
        match self {
            Dist::Values(v) => match c {
                Coord::Level(i) => v[i],
                Coord::Unit(u) => v[((u * v.len() as f64) as usize).min(v.len() - 1)],
            },
            Dist::Range { from, to, steps } => lin(*from, *to, steps),
            Dist::Scale { from, to, steps } => nominal * lin(*from, *to, steps),
            Dist::Uniform { from, to } => lin(*from, *to, &None),
            Dist::Normal {
                moments,
                truncate_sigma,
            } => {
                let Coord::Unit(u) = c else {
                    unreachable!("normal parameters are rejected in grids")
                };
                let (mean, sigma) = match *moments {
                    Moments::Absolute { mean, sigma } => (mean, sigma),
                    Moments::Relative {
                        mean_scale,
                        sigma_scale,
                    } => (mean_scale * nominal, sigma_scale * nominal.abs()),
                };
                let p = match truncate_sigma {
                    None => u,
                    Some(t) => {
                        let lo = normal::cdf(-t);
                        let hi = normal::cdf(*t);
                        lo + u * (hi - lo)
                    }
                };
                mean + sigma * normal::inv_cdf(p)
            }
        }
    }
}

/// A spec resolved against its vehicle: case k → values → a vehicle.
#[derive(Debug, Clone)]
pub struct Plan {
    pub spec: Spec,
    sampler: Sampler,
    resolved: Vec<Resolved>,
    nominals: Vec<f64>,
    base: Vehicle,
}

impl Plan {
    /// Checks every path against `vehicle` and precomputes the sampler. Errors name the
    /// spec file, the line of the parameter's `path` and `param[N].path`.
    pub fn new(spec: &Spec, vehicle: &Vehicle) -> Result<Plan, InputError> {
        let mut resolved = Vec::with_capacity(spec.params.len());
        let mut nominals = Vec::with_capacity(spec.params.len());
        for (i, p) in spec.params.iter().enumerate() {
            let r = p
                .path
                .resolve(vehicle)
                .map_err(|e| spec.param_error(i, e.message))?;
            let domain = spec.analysis.domain;
            let ignored = match domain {
                crate::spec::TimeDomain::S => crate::params::s_domain_ignores(p.path.as_str()),
                crate::spec::TimeDomain::Z => crate::params::z_domain_ignores(p.path.as_str()),
            };
            if let Some(why) = ignored {
                return Err(spec.param_error(
                    i,
                    format!(
                        "`{}` has no effect with [analysis] domain = \"{}\" ({why})",
                        p.path.as_str(),
                        domain.name()
                    ),
                ));
            }
            if spec.analysis.model == crate::spec::Model::Rigid {
                if let Some(why) = crate::params::rigid_ignores(p.path.as_str()) {
                    return Err(spec.param_error(
                        i,
                        format!(
                            "`{}` has no effect with [analysis] model = \"rigid\" ({why}); \
                             sweep it with model = \"full\" or leave it out",
                            p.path.as_str()
                        ),
                    ));
                }
            }

            let nom = r.nominal(vehicle);
            let relative = matches!(p.dist, Dist::Scale { .. })
                || matches!(
                    p.dist,
                    Dist::Normal {
                        moments: Moments::Relative { .. },
                        ..
                    }
                );
            if relative && nom == 0.0 {
                return Err(spec.param_error(
                    i,
                    format!(
                        "`{}` is 0 in the vehicle, so a relative distribution (scale, mean_scale/sigma_scale) cannot vary it; give absolute values",
                        p.path.as_str()
                    ),
                ));
            }
            if let Some(d) = crate::params::domain(p.path.as_str()) {
                if let Some((lo, hi)) = p.dist.bounds(nom) {
                    for x in [lo, hi] {
                        if !d.contains(x) {
                            return Err(spec.param_error(
                                i,
                                format!(
                                    "`{}` must be {} but the distribution reaches {x}",
                                    p.path.as_str(),
                                    d.describe()
                                ),
                            ));
                        }
                    }
                }
            }
            resolved.push(r);
            nominals.push(nom);
        }
        Ok(Plan {
            spec: spec.clone(),
            sampler: Sampler::new(spec),
            resolved,
            nominals,
            base: vehicle.clone(),
        })
    }

    /// Number of cases.
    pub fn cases(&self) -> u64 {
        self.sampler.cases()
    }

    /// The first parameter value of case k outside its physical domain, as an error message
    /// (only an untruncated normal can draw one: other distributions are checked up front).
    pub fn check_values(&self, values: &[f64]) -> Result<(), String> {
        for (p, &x) in self.spec.params.iter().zip(values) {
            if let Some(d) = crate::params::domain(p.path.as_str()) {
                if !d.contains(x) {
                    return Err(format!("{} = {x} is not {}", p.path.as_str(), d.describe()));
                }
            }
        }
        Ok(())
    }

    /// The nominal vehicle the cases are dispersed from.
    pub fn base_vehicle(&self) -> &Vehicle {
        &self.base
    }

    /// The nominal value of each parameter (in its path's units), in spec order.
    pub fn nominals(&self) -> &[f64] {
        &self.nominals
    }

    /// The parameter values of case k (< [`cases`](Self::cases)), in spec order.
    pub fn values(&self, k: u64) -> Vec<f64> {
        self.sampler
            .coords(k)
            .into_iter()
            .zip(&self.spec.params)
            .zip(&self.nominals)
            .map(|((c, p), &nom)| p.dist.value(c, nom))
            .collect()
    }

    /// The vehicle of case k: the nominal vehicle with every value applied, in spec order,
    /// relative parameters (`flex.damping_scale`) last.
    pub fn vehicle(&self, k: u64) -> Vehicle {
        let values = self.values(k);
        let mut v = self.base.clone();
        for pass in [false, true] {
            for (r, &x) in self.resolved.iter().zip(&values) {
                if r.is_relative() == pass {
                    r.apply(&mut v, x).expect("sampled values are finite");
                }
            }
        }
        v
    }
}

impl Spec {
    /// Resolves the spec against its vehicle (see [`Plan::new`]).
    pub fn resolve(&self, vehicle: &Vehicle) -> Result<Plan, InputError> {
        Plan::new(self, vehicle)
    }
}
