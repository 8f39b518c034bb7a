//! Everything disperse writes for other tools to read: model exports (JSON, NPZ) now;
//! the Parquet results schema, writer, reader, gates and HTML reports as they land.

pub mod export;
pub mod plots;
pub mod timeseries;
