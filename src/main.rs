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

/// jemalloc's options (`malloc_conf`, read at its first allocation, before `main`;
/// `_RJEM_MALLOC_CONF` in the environment overrides them): MADV_HUGEPAGE on its arenas and
/// on its own metadata; and allocations up to 32 MiB kept in the ordinary arenas, whose
/// freed pages are reused, rather than in the arena for large ones, which returns them at
/// once (jemalloc's default above 8 MiB: a 1024×640 map's three planes, the motion
/// tensors). The shipped sample's registration: 34-42k page faults -> 6-7k, about 4 % less
/// wall time; a 1024² scan 9.8k -> 2.6k faults, system time 0.21 -> 0.07 s. No threshold
/// at all kept the 4096² scan's freed textures too: its peak 904 MB -> 1.18 GB; 64 MiB 973
/// MB; 32 MiB 916 MB.
#[cfg(target_os = "linux")]
#[export_name = "_rjem_malloc_conf"]
pub static MALLOC_CONF: &[u8; 59] = b"thp:always,metadata_thp:always,oversize_threshold:33554432\0";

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
