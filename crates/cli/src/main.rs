//! The `photoform` binary: parse, run, map to an exit code.

use clap::Parser;
use photoform_cli::{Args, error_line, run};
use std::process::ExitCode;

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(status) => status.into(),
        Err(e) => {
            eprintln!("photoform: error: {}", error_line(None, &e));
            ExitCode::from(2)
        }
    }
}
