//! The `uvtrack` command line: parse, run, print the error chain once, exit code.
//!
//! Exit codes: 0 success, 1 the command ran but some items failed (or a check asked to
//! fail did), 2 usage or fatal error.

use clap::Parser;
use std::process::ExitCode;

mod cli;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
