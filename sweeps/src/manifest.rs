//! Where a sweep's manifests and parts live in its results directory. The manifest format
//! itself is part of the results dataset (`disperse_reports::manifest`).

use std::path::{Path, PathBuf};

pub use disperse_reports::manifest::*;

use crate::Shard;

/// The manifest file of a shard.
pub fn manifest_path(out: &Path, shard: Shard) -> PathBuf {
    if shard == Shard::ALL {
        out.join("manifest.json")
    } else {
        out.join(format!(
            "manifest-shard-{}-of-{}.json",
            shard.index, shard.count
        ))
    }
}

/// The name of batch `b`'s part of a table, relative to the dataset directory.
pub fn part_path(table: &str, shard: Shard, batch: u64) -> String {
    format!(
        "{table}/part-s{}of{}-b{batch:06}.parquet",
        shard.index, shard.count
    )
}
