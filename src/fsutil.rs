//! File-system helpers: atomic writes and the rule that inputs are never overwritten.

use crate::error::{Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary sibling that `write_atomic` writes before renaming onto `path`.
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = format!(".{name}.tmp{}", std::process::id());
    path.with_file_name(tmp)
}

/// Writes a file atomically: the content goes to a temporary file in the same directory,
/// which is flushed, synced and then renamed onto `path`. A crash or an error part-way
/// leaves either the old file or nothing, never half a file.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() && !dir.is_dir() {
            return Err(Error::io(
                path,
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    format!("output directory {} does not exist", dir.display()),
                ),
            ));
        }
    }
    if path.is_dir() {
        return Err(Error::format(path, "is a directory, expected a file path"));
    }
    let tmp = temp_path(path);
    let result = (|| {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w
            .into_inner()
            .map_err(|e| Error::io(&tmp, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes bytes atomically (see [`write_atomic`]).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).map_err(|e| Error::io(path, e)))
}

/// Refuses an output path that is one of the inputs (compared after resolving links).
pub fn ensure_not_input(output: &Path, inputs: &[&Path]) -> Result<()> {
    let Ok(out) = output.canonicalize() else {
        return Ok(()); // does not exist yet: cannot be an input
    };
    for input in inputs {
        if input.canonicalize().ok().as_deref() == Some(out.as_path()) {
            return Err(Error::invalid(format!(
                "{}: refusing to overwrite an input file",
                output.display()
            )));
        }
    }
    Ok(())
}

/// Checks that `path` is a regular file (not a directory, FIFO, socket or device, which
/// would block or never end), naming it in the error.
pub fn ensure_regular_file(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::format(path, "is a directory, expected a file"));
    }
    if !meta.is_file() {
        return Err(Error::format(
            path,
            "is not a regular file (a FIFO, socket or device), expected a file",
        ));
    }
    Ok(())
}

/// Reads a whole regular file, naming it in the error.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    ensure_regular_file(path)?;
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Whether `name` is a temporary file of [`write_atomic`], and the writer's process id.
fn temp_owner(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?;
    let at = rest.rfind(".tmp")?;
    let pid = &rest[at + 4..];
    if at == 0 || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` may still be running (and writing its temporary files).
fn may_be_running(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true // cannot tell: leave the file alone
    }
}

/// Removes the temporary files that [`write_atomic`] left in `dir` when its process was
/// killed part-way (those of processes still running are left alone). Returns how many
/// were removed.
pub fn remove_stale_temps(dir: &Path) -> Result<usize> {
    let mut removed = 0;
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(temp_owner) else {
            continue;
        };
        if !may_be_running(pid) && entry.file_type().is_ok_and(|t| t.is_file()) {
            std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            removed += 1;
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes_atomic(&p, b"one").unwrap();
        write_bytes_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn failed_write_keeps_old_content() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes_atomic(&p, b"old").unwrap();
        let r = write_atomic(&p, |w| {
            w.write_all(b"partial").unwrap();
            Err(Error::invalid("boom"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn stale_temps_of_dead_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let mine = temp_path(&dir.path().join("a.obj"));
        std::fs::write(&mine, b"mine").unwrap();
        // pid 4294967295 cannot exist on Linux (pid_max is at most 2^22)
        let dead = dir.path().join(".b.obj.tmp4294967295");
        std::fs::write(&dead, b"dead").unwrap();
        std::fs::write(dir.path().join(".hidden.tmpx"), b"not ours").unwrap();
        std::fs::write(dir.path().join("c.obj"), b"keep").unwrap();
        let n = remove_stale_temps(dir.path()).unwrap();
        assert_eq!(n, usize::from(cfg!(target_os = "linux")));
        assert!(mine.exists());
        assert_eq!(dead.exists(), !cfg!(target_os = "linux"));
        assert!(dir.path().join("c.obj").exists());
        assert_eq!(temp_owner(".a.obj.tmp12"), Some(12));
        assert_eq!(temp_owner("a.obj.tmp12"), None);
        assert_eq!(temp_owner(".tmp12"), None);
    }

    #[test]
    fn fifo_and_directory_are_refused_without_blocking() {
        let dir = tempfile::tempdir().unwrap();
        let e = read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("directory"), "{e}");
        #[cfg(unix)]
        {
            let fifo = dir.path().join("pipe.obj");
            let ok = std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .is_ok_and(|s| s.success());
            if ok {
                let e = read(&fifo).unwrap_err().to_string();
                assert!(e.contains("pipe.obj") && e.contains("regular"), "{e}");
            }
        }
    }

    #[test]
    fn missing_directory_is_an_error_naming_the_path() {
        let e = write_bytes_atomic(Path::new("/nonexistent-dir-xyz/a.txt"), b"x").unwrap_err();
        assert!(e.to_string().contains("nonexistent-dir-xyz"));
    }
}
