//! `microsteer reproduce`: the thesis's experiments on the twin, as a markdown report, CSV
//! samples and SVG plots (or one JSON object of every metric).

use std::path::PathBuf;

use anyhow::Context;
use microsteer::experiments::{report, suite};

use super::usage;

#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// Output folder.
    #[arg(long, default_value = "out/reproduce")]
    out: PathBuf,
    /// Print one JSON object of every metric on stdout.
    #[arg(long)]
    json: bool,
    /// Seed of the twin.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only these experiments (comma-separated keys: step, circle, figure_eight,
    /// square_simple, square_smooth, allocation, potential, local_minimum, astar, combined).
    #[arg(long)]
    only: Option<String>,
}

pub fn run(args: ReproduceArgs) -> anyhow::Result<()> {
    let ReproduceArgs {
        out,
        json,
        seed,
        only,
    } = args;
    let keys: Vec<&str> = suite::experiments().iter().map(|e| e.key).collect();
    let wanted: Option<Vec<String>> = only
        .as_deref()
        .map(|o| o.split(',').map(|k| k.trim().to_string()).collect());
    if let Some(w) = &wanted {
        if let Some(bad) = w.iter().find(|k| !keys.contains(&k.as_str())) {
            return Err(usage(format!(
                "unknown experiment `{bad}`: use {}",
                keys.join(", ")
            )));
        }
    }
    let started = std::time::Instant::now();
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(4);
    eprintln!(
        "reproducing the thesis's experiments on the digital twin (simulated), {threads} at a time"
    );
    let results = suite::run_all(seed, threads, wanted.as_deref(), &|line| {
        eprintln!("{line}")
    })?;
    let wall = started.elapsed().as_secs_f64();
    report::write_all(&out, &results, seed, wall)
        .with_context(|| format!("writing {}", out.display()))?;
    if json {
        println!("{}", report::metrics_json(&results));
    } else {
        println!("{}", report::markdown(&results, seed, wall));
    }
    eprintln!(
        "wrote {}/report.md, runs/*.csv, plots/*.svg in {wall:.0} s",
        out.display()
    );
    Ok(())
}
