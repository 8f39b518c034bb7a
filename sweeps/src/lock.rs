//! One writer per shard of a results directory.
//!
//! A run holds an exclusive `flock` on `OUT/.sweep-lock` (or `OUT/.sweep-lock-shard-i-of-N`)
//! for as long as it writes, so a second process for the same shard — a duplicated
//! Kubernetes pod, a user starting the same sweep twice — is refused instead of racing on the
//! same part names. The file names the holder for that message. The kernel drops the lock
//! when its process dies, however it dies, so the lock of a killed run is simply taken over
//! (and said so); nothing needs cleaning up.

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::Shard;

/// The lock file of a shard.
pub fn lock_path(out: &Path, shard: Shard) -> PathBuf {
    if shard == Shard::ALL {
        out.join(".sweep-lock")
    } else {
        out.join(format!(
            ".sweep-lock-shard-{}-of-{}",
            shard.index, shard.count
        ))
    }
}

/// A held lock; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct DirLock {
    file: File,
    /// The previous holder named in the file, if it was not running any more.
    pub taken_over: Option<String>,
}

fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_else(|_| "?".to_owned())
}

/// Why the lock could not be taken: the holder's description, or an I/O error.
#[derive(Debug)]
pub enum LockError {
    Held { path: PathBuf, holder: String },
    Io(io::Error),
}

#[cfg(unix)]
fn try_flock(f: &File) -> io::Result<bool> {
    use std::os::unix::io::AsRawFd;
    // SAFETY: flock on a file descriptor we own; no memory is passed.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r == 0 {
        return Ok(true);
    }
    let e = io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(e)
    }
}

#[cfg(not(unix))]
fn try_flock(_f: &File) -> io::Result<bool> {
    Ok(true)
}

/// Takes the lock of `shard` in `out` (which must exist).
pub fn acquire(out: &Path, shard: Shard) -> Result<DirLock, LockError> {
    let path = lock_path(out, shard);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| LockError::Io(io::Error::new(e.kind(), format!("{}: {e}", path.display()))))?;
    let mut previous = String::new();
    let _ = file.read_to_string(&mut previous);
    let previous = previous.trim().to_owned();
    if !try_flock(&file).map_err(LockError::Io)? {
        return Err(LockError::Held {
            path,
            holder: if previous.is_empty() {
                "another process".into()
            } else {
                previous
            },
        });
    }
    let me = format!(
        "pid {} on host {}, started at unix time {}",
        std::process::id(),
        host(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
    );
    let write = |f: &mut File| -> io::Result<()> {
        f.set_len(0)?;
        f.seek(SeekFrom::Start(0))?;
        writeln!(f, "{me}")?;
        f.sync_all()
    };
    write(&mut file).map_err(LockError::Io)?;
    Ok(DirLock {
        file,
        taken_over: (!previous.is_empty()).then_some(previous),
    })
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // An empty file says the last holder finished; a name left in it says it was killed.
        let _ = self.file.set_len(0);
    }
}
