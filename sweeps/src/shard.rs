//! `--shard i/N`: a deterministic subset of the cases, so N machines can split a sweep.
//! Shard i of N (0 ≤ i < N) holds the cases k with k mod N = i; the N shards are disjoint
//! and together hold every case.

use std::fmt;
use std::str::FromStr;

/// A bad `--shard` argument.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad shard `{text}`: {message}")]
pub struct ShardError {
    pub text: String,
    pub message: String,
}

/// Shard `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    /// The whole sweep as one shard.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count` (`index < count`).
    pub fn new(index: u64, count: u64) -> Result<Shard, ShardError> {
        let text = format!("{index}/{count}");
        if count == 0 {
            return Err(ShardError {
                text,
                message: "the shard count N must be at least 1".into(),
            });
        }
        if index >= count {
            return Err(ShardError {
                text,
                message: format!("the shard index must be in 0..{count} (0-based), found {index}"),
            });
        }
        Ok(Shard { index, count })
    }

    /// Whether case k belongs to this shard.
    pub fn contains(&self, k: u64) -> bool {
        k % self.count == self.index
    }

    /// The cases of this shard among `total`, ascending.
    pub fn cases(&self, total: u64) -> impl Iterator<Item = u64> {
        (self.index..total).step_by(self.count as usize)
    }

    /// How many of `total` cases this shard holds.
    pub fn len(&self, total: u64) -> u64 {
        if total <= self.index {
            0
        } else {
            (total - self.index - 1) / self.count + 1
        }
    }

    /// Whether this shard holds none of `total` cases.
    pub fn is_empty(&self, total: u64) -> bool {
        self.len(total) == 0
    }
}

impl FromStr for Shard {
    type Err = ShardError;

    /// Parses `i/N` (0-based i, surrounding spaces allowed).
    fn from_str(s: &str) -> Result<Shard, ShardError> {
        let bad = |message: String| ShardError {
            text: s.to_owned(),
            message,
        };
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| bad("expected `i/N`, e.g. `0/4` (i from 0 to N − 1)".into()))?;
        let num = |part: &str, what: &str| {
            part.trim().parse::<u64>().map_err(|_| {
                bad(format!(
                    "the {what} `{}` is not a non-negative integer",
                    part.trim()
                ))
            })
        };
        let (i, n) = (num(i, "shard index")?, num(n, "shard count")?);
        Shard::new(i, n).map_err(|e| bad(e.message))
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}
