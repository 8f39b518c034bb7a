//! `disperse query DIR "SQL"`: SQL over a results directory with the five tables registered
//! (`cases`, `margins`, `crossovers`, `limit_cycles`, `eigenvalues`), by DataFusion. Built
//! with `--features query` (DataFusion is a large build); otherwise the command says so.

use std::path::PathBuf;

use anyhow::Result;

#[derive(clap::Args)]
pub struct QueryArgs {
    /// Results directory of a sweep.
    pub dir: PathBuf,
    /// The query; tables `cases`, `margins`, `crossovers`, `limit_cycles`, `eigenvalues`.
    /// Swept parameters are columns of `cases` named by their path: quote them
    /// (`"flight.qbar_psf"`).
    pub sql: String,
    /// Print CSV (with a header) instead of a table.
    #[arg(long, conflicts_with = "json")]
    pub csv: bool,
    /// Print a JSON array of row objects instead of a table (infinite values as null).
    #[arg(long)]
    pub json: bool,
}

#[cfg(not(feature = "query"))]
pub fn run(_args: &QueryArgs) -> Result<()> {
    anyhow::bail!(
        "this disperse was built without SQL support: build it with \
         `cargo build --release --features query` (or query the Parquet files with DuckDB, \
         see the README's \"Querying results\")"
    )
}

#[cfg(feature = "query")]
pub fn run(args: &QueryArgs) -> Result<()> {
    use std::io::Write;
    use std::sync::Arc;

    use anyhow::{anyhow, Context};
    use datafusion::arrow::array::RecordBatch;
    use datafusion::datasource::file_format::options::ReadOptions;
    use datafusion::datasource::listing::{ListingTable, ListingTableConfig, ListingTableUrl};
    use datafusion::prelude::{ParquetReadOptions, SessionContext};
    use disperse_reports::dataset::Dataset;
    use disperse_reports::results::TABLES;

    // Fail closed: only a directory whose every listed part checks out is queried, and each
    // table reads exactly the parts its manifests list (Dataset::open also refuses a Parquet
    // file that no manifest lists).
    let ds = Dataset::open(&args.dir)?;
    ds.verify(&TABLES)?;
    for gap in ds.gaps() {
        eprintln!("disperse: warning: incomplete results: {gap}");
    }
    let dir = std::path::absolute(&ds.dir)
        .with_context(|| format!("{}: cannot resolve the path", ds.dir.display()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .build()
        .context("starting the query runtime")?;
    let (schema, batches) = runtime.block_on(async {
        let ctx = SessionContext::new();
        for t in TABLES {
            let schema = ds.schema(t);
            let parts = ds.parts(t);
            if parts.is_empty() {
                // A table the sweep did not fill (e.g. `limit_cycles` without the DF check):
                // present and empty, with its documented columns.
                ctx.register_batch(t, RecordBatch::new_empty(schema))?;
                continue;
            }
            // One URL per listed file, made from the path (not parsed as a glob, so a
            // directory name with `*` or `[` is read as it is).
            let urls = parts
                .iter()
                .map(|p| {
                    let path = dir.join(&p.file.path);
                    let url = url::Url::from_file_path(&path).map_err(|()| {
                        anyhow!("{}: cannot be read as a file URL", path.display())
                    })?;
                    Ok(ListingTableUrl::try_new(url, None)?)
                })
                .collect::<Result<Vec<_>>>()?;
            let options = ParquetReadOptions::default()
                .file_extension(".parquet")
                .to_listing_options(&ctx.copied_config(), ctx.copied_table_options());
            let config = ListingTableConfig::new_with_multi_paths(urls)
                .with_listing_options(options)
                .with_schema(schema);
            ctx.register_table(t, Arc::new(ListingTable::try_new(config)?))?;
        }
        let df = ctx.sql(&args.sql).await.map_err(query_error)?;
        let schema: datafusion::arrow::datatypes::SchemaRef = df.schema().inner().clone();
        let batches = df.collect().await.map_err(query_error)?;
        anyhow::Ok((schema, batches))
    })?;
    // With no rows, still print the columns (the CSV header, the table's head).
    let batches = if batches.iter().all(|b| b.num_rows() == 0) {
        vec![RecordBatch::new_empty(schema.clone())]
    } else {
        batches
    };
    let mut out = std::io::stdout().lock();
    if args.csv {
        let mut w = datafusion::arrow::csv::WriterBuilder::new()
            .with_header(true)
            .build(&mut out);
        for b in &batches {
            w.write(b)?;
        }
    } else if args.json {
        // Every column in every row, nulls included, so rows read the same in any client.
        let mut w = datafusion::arrow::json::WriterBuilder::new()
            .with_explicit_nulls(true)
            .build::<_, datafusion::arrow::json::writer::JsonArray>(&mut out);
        let refs: Vec<&RecordBatch> = batches.iter().collect();
        w.write_batches(&refs)?;
        w.finish()?;
        drop(w);
        writeln!(out)?;
    } else {
        writeln!(
            out,
            "{}",
            datafusion::arrow::util::pretty::pretty_format_batches_with_schema(schema, &batches)?
        )?;
    }
    Ok(())
}

/// A DataFusion error as one message (its chain repeats the same text): the parser's own
/// words for a syntax error, the tables there are for an unknown one.
#[cfg(feature = "query")]
fn query_error(e: datafusion::error::DataFusionError) -> anyhow::Error {
    use datafusion::error::DataFusionError;
    match e.find_root() {
        DataFusionError::SQL(p, _) => anyhow::anyhow!("query: {p}"),
        DataFusionError::Plan(m) if m.starts_with("table '") && m.ends_with("not found") => {
            anyhow::anyhow!(
                "query: {m} (the tables are {})",
                disperse_reports::results::TABLES.join(", ")
            )
        }
        _ => anyhow::anyhow!("query: {}", e.strip_backtrace()),
    }
}
