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
mod gallery;
mod output;

pub use args::*;
pub use commands::ps::{PsConfig, Summary, process_dataset, run_ps_task};

use anyhow::{Context, Result, bail};
use commands::{benchmark, calibrate, colour, constancy, integrate, intrinsic, ps, render};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use output::{OutDir, is_output_error, stem, unique_names};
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

/// Runs `photoform ps ARGS...` on one dataset as a task of a distributed
/// batch ([`run_ps_task`]), `argv` without the program name (`["ps",
/// DATASET, "-o", OUT, ...]`); returns the text of its `summary.json`.
/// `--jobs` is ignored (the caller's thread pool runs the task).
///
/// # Errors
/// A usage error (clap's message) or the dataset's failure.
pub fn ps_task<T: Into<std::ffi::OsString> + Clone>(argv: &[T]) -> Result<String> {
    let all = std::iter::once(std::ffi::OsString::from("photoform"))
        .chain(argv.iter().cloned().map(Into::into));
    let args = <Args as clap::Parser>::try_parse_from(all)
        .map_err(|e| anyhow::anyhow!("{}", e.render()))?;
    match args.command {
        Command::Ps(ps) => {
            let cfg = PsConfig::from_args(&ps)?;
            let s = run_ps_task(&ps, &cfg, args.force)?;
            Ok(serde_json::to_string_pretty(&s)?)
        }
        _ => bail!("a task runs `ps`: the arguments must start with \"ps\""),
    }
}

/// The most worker threads `--jobs` may ask for (each reserves a stack).
pub const MAX_JOBS: usize = photoform::limits::MAX_THREADS;

/// Drops the inputs of a batch given again (the same file or folder by
/// another path, e.g. `data/* data/ball`), each with a note: every input
/// is processed once.
fn distinct_inputs(command: &mut Command) {
    let inputs = match command {
        Command::Ps(a) => &mut a.datasets,
        Command::Benchmark(a) => &mut a.datasets,
        Command::Constancy(ConstancyCommand::Correct(a)) => &mut a.images,
        Command::Constancy(ConstancyCommand::Estimate(a)) => &mut a.images,
        Command::Constancy(ConstancyCommand::Train(a)) => &mut a.datasets,
        Command::Constancy(ConstancyCommand::Evaluate(a)) => &mut a.datasets,
        Command::Colour(ColourCommand::Convert(a)) => &mut a.images,
        // weiss takes its images as one stack (a repeat is a frame, and an
        // error message should count what was given): only retinex's
        // images are each their own input.
        Command::Intrinsic(IntrinsicCommand::Decompose(a))
            if matches!(
                a.method.parse(),
                Ok(photoform::intrinsic::DecompositionMethod::Retinex)
            ) =>
        {
            &mut a.inputs
        }
        _ => return,
    };
    let mut seen = std::collections::HashMap::<PathBuf, PathBuf>::new();
    inputs.retain(|p| {
        let key = p.canonicalize().unwrap_or_else(|_| p.clone());
        match seen.get(&key) {
            Some(first) => {
                eprintln!(
                    "note: {} is {} given again: processed once",
                    p.display(),
                    first.display()
                );
                false
            }
            None => {
                seen.insert(key, p.clone());
                true
            }
        }
    });
}

/// Runs the parsed command.
///
/// # Errors
/// Usage errors and fatal errors (exit 2). Failures of single datasets are
/// reported on stderr and give [`Status::PartialFailure`].
pub fn run(args: Args) -> Result<Status> {
    output::handle_interrupts()?;
    let from_env = match std::env::var("PHOTOFORM_NUM_THREADS") {
        Ok(v) if !v.trim().is_empty() && args.jobs.is_none() => Some(
            v.trim()
                .parse::<usize>()
                .ok()
                .filter(|n| (1..=MAX_JOBS).contains(n))
                .with_context(|| {
                    format!("PHOTOFORM_NUM_THREADS={v:?}: expected 1 to {MAX_JOBS} worker threads")
                })?,
        ),
        _ => None,
    };
    if let Some(n) = args.jobs.or(from_env) {
        if n == 0 || n > MAX_JOBS {
            bail!("--jobs {n}: expected 1 to {MAX_JOBS} worker threads");
        }
        let cores = std::thread::available_parallelism().map_or(1, usize::from);
        if n > 2 * cores {
            eprintln!(
                "note: {n} worker threads for the {cores} hardware threads this process may use: \
                 an oversubscribed pool runs slower, not faster"
            );
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the worker threads")?;
    }
    // A limit that does not parse would be ignored (half the memory
    // instead): say so rather than run on a limit the user did not set.
    if let Some(v) = std::env::var_os(photoform::limits::MEMORY_ENV)
        && !v.is_empty()
        && v.to_str().and_then(photoform::limits::parse_size).is_none()
    {
        bail!(
            "{}={v:?}: expected a size such as 512M, 4G or 1.5G",
            photoform::limits::MEMORY_ENV
        );
    }
    let (quiet, force) = (args.quiet, args.force);
    let mut command = args.command;
    distinct_inputs(&mut command);
    match command {
        Command::Ps(ps) => {
            let cfg = PsConfig::from_args(&ps)?;
            ps::run_ps(&ps, &cfg, quiet, force)
        }
        Command::Calibrate(c) => calibrate::run_calibrate(&c, quiet, force),
        Command::Integrate(i) => integrate::run_integrate(&i, force),
        Command::Constancy(ConstancyCommand::Correct(c)) => {
            constancy::run_correct(&c, quiet, force)
        }
        Command::Constancy(ConstancyCommand::Evaluate(e)) => constancy::run_evaluate(&e, force),
        Command::Constancy(ConstancyCommand::Estimate(e)) => constancy::run_estimate(&e, force),
        Command::Constancy(ConstancyCommand::Train(t)) => constancy::run_train(&t, quiet, force),
        Command::Colour(ColourCommand::Convert(c)) => colour::run_convert(&c, quiet, force),
        Command::Intrinsic(IntrinsicCommand::Compose(c)) => intrinsic::run_compose(&c, force),
        Command::Intrinsic(IntrinsicCommand::Recolour(c)) => intrinsic::run_recolour(&c, force),
        Command::Intrinsic(IntrinsicCommand::Decompose(c)) => {
            intrinsic::run_decompose(&c, quiet, force)
        }
        Command::Render(r) => render::run_render(&r, force),
        Command::Benchmark(b) => benchmark::run_benchmark(&b, quiet, force),
        Command::Demo(d) => render::run_demo(&d.output, quiet, force),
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

/// A core parameter error in the words of the command line: the option's
/// name (`shadow_threshold`) replaced by its flag (`--threshold`).
pub(crate) fn flag(e: photoform::Error, names: &[(&str, &str)]) -> anyhow::Error {
    match e {
        photoform::Error::Parameter { name, message } => {
            let shown = names
                .iter()
                .find(|(n, _)| *n == name)
                .map_or(name.as_str(), |(_, f)| f);
            // Options named in the message (`shadow_threshold`, `black`),
            // as flags too: whole words of four letters or more, the option
            // itself only where its name cannot be an ordinary word (an
            // underscore: `trim_bright`, not `space` in "unknown colour space").
            let message = names
                .iter()
                .filter(|(n, _)| n.len() >= 4 && (*n != name || n.contains('_')))
                .fold(message, |m, (n, f)| replace_word(&m, n, f));
            anyhow::anyhow!("{shown} {message}")
        }
        photoform::Error::TooLarge { what, message } => {
            let shown = names
                .iter()
                .find(|(n, _)| *n == what)
                .map_or(what.as_str(), |(_, f)| f);
            anyhow::anyhow!("{shown}: {message}")
        }
        e => e.into(),
    }
}

/// An error in one line: the chain of causes joined by `: `, each OS error
/// once (a cause already in the text is not repeated), prefixed with
/// `input` unless the message already starts with it.
pub fn error_line(input: Option<&Path>, e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if text.contains(&c) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&c);
    }
    match input.map(|p| p.display().to_string()) {
        Some(p) if !text.starts_with(&p) => format!("{p}: {text}"),
        _ => text,
    }
}

/// `text` with every whole-word `word` replaced by `by`.
fn replace_word(text: &str, word: &str, by: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    let is_word = |c: Option<char>| c.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '-');
    while let Some(i) = rest.find(word) {
        let before = if i > 0 {
            rest[..i].chars().last()
        } else {
            out.chars().last()
        };
        let after = rest[i + word.len()..].chars().next();
        out.push_str(&rest[..i]);
        if is_word(before) || is_word(after) {
            out.push_str(word);
        } else {
            out.push_str(by);
        }
        rest = &rest[i + word.len()..];
    }
    out.push_str(rest);
    out
}

/// Set once stdout is closed (`photoform ... | head`).
static STDOUT_CLOSED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Prints a line to stdout. A closed pipe is not an error (as ripgrep): the
/// run goes on quietly, outputs are still written, the exit status is kept.
pub(crate) fn say(line: &str) {
    use std::sync::atomic::Ordering;
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|()| out.flush())
        && e.kind() == std::io::ErrorKind::BrokenPipe
    {
        STDOUT_CLOSED.store(true, Ordering::Relaxed);
    }
}

/// How a batch moves each input's staged outputs into the output folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Commit {
    /// The staged files go into the output folder itself.
    Files,
    /// The staging folder becomes `OUT/<name>/`.
    Folder,
}

/// Runs `one` on every input with a progress bar. Each input writes into a
/// staging folder (`one` gets the input, the folder and the input's unique
/// output name from `names`), committed per `commit` when it succeeds (the
/// line printed names the outputs where they end up); a failure is
/// reported with the input's name and the rest go on.
///
/// # Errors
/// An output error (the folder cannot be written): fatal, exit 2.
pub(crate) fn batch(
    inputs: &[PathBuf],
    names: &[String],
    out: &mut OutDir,
    commit: Commit,
    quiet: bool,
    mut one: impl FnMut(&Path, &Path, &str) -> Result<String>,
) -> Result<Status> {
    let bar = progress(inputs.len(), quiet);
    let mut failed = 0;
    for (path, name) in inputs.iter().zip(names) {
        bar.set_message(name.clone());
        let stage = out.stage()?;
        // The line names the staged files: show them where they end up.
        let staged = stage.path().display().to_string();
        let result = one(path, stage.path(), name).and_then(|line| {
            let shown = match commit {
                Commit::Files => {
                    out.commit_files(stage)?;
                    out.path().to_path_buf()
                }
                Commit::Folder => out.commit_folder(stage, name)?,
            };
            Ok(line.replace(&staged, &shown.display().to_string()))
        });
        match result {
            Ok(line) => bar.suspend(|| say(&line)),
            Err(e) if is_output_error(&e, out.path()) => {
                bar.finish_and_clear();
                return Err(e);
            }
            Err(e) => {
                failed += 1;
                bar.suspend(|| eprintln!("photoform: error: {}", error_line(Some(path), &e)));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(if failed == 0 {
        Status::Success
    } else {
        Status::PartialFailure
    })
}

/// [`batch`] writing each input's files into `out`, named by file stem.
///
/// # Errors
/// As [`batch`].
pub(crate) fn batch_files(
    inputs: &[PathBuf],
    out: &mut OutDir,
    quiet: bool,
    one: impl FnMut(&Path, &Path, &str) -> Result<String>,
) -> Result<Status> {
    let names = unique_names(inputs, stem);
    batch(inputs, &names, out, Commit::Files, quiet, one)
}

/// Unique output names of datasets: the folder name, with `-2`, `-3` ...
/// for repeats.
pub(crate) fn output_names(datasets: &[PathBuf]) -> Vec<String> {
    unique_names(datasets, |d| {
        d.canonicalize()
            .unwrap_or_else(|_| d.to_path_buf())
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataset".into())
    })
}
