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

    use anyhow::Context;
    use datafusion::arrow::array::RecordBatch;
    use datafusion::prelude::{ParquetReadOptions, SessionContext};
    use disperse_reports::dataset::Dataset;
    use disperse_reports::results::TABLES;

    // Fail closed: only a directory whose every listed part checks out is queried, and no
    // file outside the manifests is seen (Dataset::open refuses unlisted parts).
    let ds = Dataset::open(&args.dir)?;
    ds.verify(&TABLES)?;
    for gap in ds.gaps() {
        eprintln!("disperse: warning: incomplete results: {gap}");
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .context("starting the query runtime")?;
    let batches: Vec<RecordBatch> = runtime.block_on(async {
        let ctx = SessionContext::new();
        for t in TABLES {
            let schema = ds.schema(t);
            if ds.parts(t).is_empty() {
                // A table the sweep did not fill (e.g. `limit_cycles` without the DF check):
                // present and empty, with its documented columns.
                ctx.register_batch(t, RecordBatch::new_empty(schema))?;
            } else {
                let dir = ds.dir.join(t);
                let opts = ParquetReadOptions::default()
                    .file_extension(".parquet")
                    .schema(&schema);
                ctx.register_parquet(t, &format!("{}/", dir.display()), opts)
                    .await?;
            }
        }
        let df = ctx.sql(&args.sql).await?;
        df.collect().await
    })?;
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
            datafusion::arrow::util::pretty::pretty_format_batches(&batches)?
        )?;
    }
    Ok(())
}
