//! Everything disperse writes for other tools to read: model exports (JSON, NPZ), the Parquet
//! results dataset of a sweep (schema, writer, reader; `reports/SCHEMA.md`; the file operations
//! behind a trait with a fault-injecting implementation, `storage`) and SVG plots.

pub mod dataset;
pub mod export;
#[doc(hidden)]
pub mod fuzz;
pub mod gate;
pub mod manifest;
pub mod plots;
pub mod report;
pub mod results;
pub mod storage;
pub mod summary;
pub mod timeseries;
