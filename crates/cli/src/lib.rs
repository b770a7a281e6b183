//! The `photoform` command line: arguments, validated configuration, runs.
//!
//! `main.rs` only parses the arguments and maps the result to an exit code:
//! 0 everything succeeded, 1 some inputs failed (each reported, the rest
//! completed), 2 usage or fatal error. `args.rs` holds the clap tree,
//! `commands/` one file per command, `output.rs` the output rule every
//! command writes through.

mod args;
mod commands;
mod font;

pub use args::*;
pub use commands::ps::{PsConfig, Summary, process_dataset};

use anyhow::{Context, Result, bail};
use commands::{colour, constancy, integrate, intrinsic, ps, render};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Everything succeeded.
    Success,
    /// Some inputs failed; the rest completed.
    PartialFailure,
}

impl From<Status> for ExitCode {
    fn from(s: Status) -> Self {
        match s {
            Status::Success => ExitCode::SUCCESS,
            Status::PartialFailure => ExitCode::from(1),
        }
    }
}

/// Runs the parsed command.
///
/// # Errors
/// Usage errors and fatal errors (exit 2). Failures of single datasets are
/// reported on stderr and give [`Status::PartialFailure`].
pub fn run(args: Args) -> Result<Status> {
    if let Some(n) = args.jobs {
        if n == 0 {
            bail!("--jobs must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the worker threads")?;
    }
    match args.command {
        Command::Ps(ps) => {
            let cfg = PsConfig::from_args(&ps)?;
            ps::run_ps(&ps.datasets, &ps.output, &cfg, args.quiet)
        }
        Command::Integrate(i) => integrate::run_integrate(&i),
        Command::Constancy(ConstancyCommand::Correct(c)) => constancy::run_correct(&c, args.quiet),
        Command::Constancy(ConstancyCommand::Evaluate(e)) => constancy::run_evaluate(&e),
        Command::Colour(ColourCommand::Convert(c)) => colour::run_convert(&c, args.quiet),
        Command::Intrinsic(IntrinsicCommand::Compose(c)) => intrinsic::run_compose(&c),
        Command::Intrinsic(IntrinsicCommand::Recolour(c)) => intrinsic::run_recolour(&c),
        Command::Intrinsic(IntrinsicCommand::Decompose(c)) => {
            intrinsic::run_decompose(&c, args.quiet)
        }
        Command::Render(r) => render::run_render(&r),
        Command::Demo(d) => render::run_demo(&d.output, args.quiet),
    }
}

pub(crate) fn progress(n: usize, quiet: bool) -> ProgressBar {
    let bar = ProgressBar::new(n as u64);
    if quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    if let Ok(style) = ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} [{elapsed}]") {
        bar.set_style(style);
    }
    bar
}

/// Prints a line to stdout; a closed pipe is not an error.
pub(crate) fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
}

/// Runs `one` on every file with a progress bar: each success prints its
/// line, each failure is reported with the file's name and the rest go on;
/// [`Status::PartialFailure`] if any failed.
pub(crate) fn batch(
    files: &[PathBuf],
    quiet: bool,
    mut one: impl FnMut(&Path) -> Result<String>,
) -> Status {
    let bar = progress(files.len(), quiet);
    let mut failed = 0;
    for path in files {
        match one(path) {
            Ok(line) => bar.suspend(|| say(&line)),
            Err(e) => {
                failed += 1;
                bar.suspend(|| eprintln!("photoform: error: {}: {e:#}", path.display()));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if failed == 0 {
        Status::Success
    } else {
        Status::PartialFailure
    }
}

/// Unique output names: the folder name, with `-2`, `-3` ... for repeats.
pub(crate) fn output_names(datasets: &[PathBuf]) -> Vec<String> {
    let mut seen = std::collections::HashMap::<String, usize>::new();
    datasets
        .iter()
        .map(|d| {
            let base = d
                .canonicalize()
                .unwrap_or_else(|_| d.clone())
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "dataset".into());
            let k = seen.entry(base.clone()).or_insert(0);
            *k += 1;
            if *k == 1 { base } else { format!("{base}-{k}") }
        })
        .collect()
}
