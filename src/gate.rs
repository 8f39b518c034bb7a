//! `disperse gate`: judge a results directory against a thresholds file. Exit 0 when every
//! check passes, 1 when one fails, 2 when the inputs cannot be used.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use disperse_reports::dataset::Dataset;
use disperse_reports::gate::{self, output, GateOutcome, Thresholds};
use disperse_reports::results::write_atomic;

use crate::BadInput;

#[derive(clap::Args)]
pub struct GateArgs {
    /// Results directory of a sweep.
    pub dir: PathBuf,
    /// Thresholds file (TOML, see reports/GATE.md and examples/gates/).
    #[arg(long)]
    pub thresholds: PathBuf,
    /// A previous results directory: also fail rules whose value regressed against it by more
    /// than their `max_regression`.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// Write JUnit XML here (one test case per check).
    #[arg(long)]
    pub junit: Option<PathBuf>,
    /// Write a Markdown summary here.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Write the outcome as JSON here (every rule's value, counts and worst cases).
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The gate ran and at least one check failed (exit status 1).
#[derive(Debug)]
pub struct GateFailed;

impl std::fmt::Display for GateFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("gate failed")
    }
}

impl std::error::Error for GateFailed {}

fn judge(dir: &Path, t: &Thresholds) -> Result<GateOutcome> {
    let ds = Dataset::open(dir)?;
    Ok(gate::evaluate(&ds, t)?)
}

fn write(path: &Path, text: &str) -> Result<()> {
    write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

pub fn run(args: &GateArgs) -> Result<()> {
    let file = args.thresholds.display().to_string();
    let text = fs::read_to_string(&args.thresholds).with_context(|| format!("reading {file}"))?;
    let t = Thresholds::parse(&file, &text).map_err(BadInput)?;
    let judged = judge(&args.dir, &t).and_then(|mut o| {
        if let Some(b) = &args.baseline {
            let base = judge(b, &t).with_context(|| format!("baseline {}", b.display()))?;
            gate::compare(&mut o, &base, &t);
        }
        Ok(o)
    });
    let o = match judged {
        Ok(o) => o,
        Err(e) => {
            // Unusable results still give CI a report to show, with the reason.
            if let Some(j) = &args.junit {
                write(j, &output::junit_error(&t.name, &format!("{e:#}")))?;
            }
            return Err(e.context("the results cannot be judged"));
        }
    };
    print!("{}", output::text(&o, &t));
    if let Some(j) = &args.junit {
        write(j, &output::junit(&o, &t))?;
    }
    if let Some(m) = &args.markdown {
        write(m, &output::markdown(&o, &t))?;
    }
    if let Some(j) = &args.json {
        write(j, &format!("{:#}\n", output::json(&o)))?;
    }
    if o.passed() {
        Ok(())
    } else {
        Err(GateFailed.into())
    }
}
