//! The `uvtrack` command line: parse, run, print the error chain once, exit code.
//!
//! Exit codes: 0 success, 1 the command ran but some items failed (or a check asked to
//! fail did), 2 usage or fatal error.

use clap::Parser;
use std::process::ExitCode;

mod cli;

// jemalloc as the binary's allocator, its arenas in transparent huge pages. A flow or a
// registration touches tens to hundreds of megabytes of fresh buffers, and a 4 KiB page
// fault costs 3.7 µs on the 2-core VMs we measure on (64 MiB first touched in 61 ms, in
// 7.6 ms as huge pages): a `fast` 640×480 flow took 13.1k faults with glibc's malloc and
// 1.3k with this, its time through the CLI 0.067 -> 0.048 s (best of 12) and 0.091 ->
// 0.069 s (median). The library and the Python module keep their host's allocator.
#[cfg(target_os = "linux")]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

/// jemalloc's options (`malloc_conf`, read at its first allocation, before `main`):
/// MADV_HUGEPAGE on its arenas and on its own metadata.
#[cfg(target_os = "linux")]
#[export_name = "_rjem_malloc_conf"]
pub static MALLOC_CONF: &[u8; 31] = b"thp:always,metadata_thp:always\0";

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
