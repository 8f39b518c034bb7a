//! The file operations a results directory is written with, behind one trait, so that tests
//! can fail or lose any of them (in the manner of SQLite's test VFS).
//!
//! A file becomes visible only as the last step of [`write_atomic_with`]: create a temporary
//! name, write, fsync, rename into place, fsync the directory. An error at any step abandons
//! that file (the temporary is removed where possible) and is returned; nothing is retried —
//! in particular not an fsync, whose failure may have dropped the dirty pages it was asked to
//! write (a second fsync can then "succeed" on lost data). The caller rewrites the whole file
//! on its next attempt (a resume).
//!
//! [`Disk`] is the real file system. [`FaultyDisk`] wraps it for tests: it counts every
//! operation and can fail the Nth one of a kind with a chosen error (EIO, disk full,
//! read-only), or simulate a power loss at the Nth operation: from then on every operation
//! fails, and on disk every write not yet fsync'd is garbled or cut short and every rename not
//! yet made durable by a directory fsync is undone (the old file, if it replaced one, comes
//! back).

use std::collections::HashMap;
use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A file being written; [`Storage::sync`] makes it durable.
pub trait StorageFile: Write + Send {
    /// fsync: the content written so far is on stable storage when this returns Ok.
    fn sync(&mut self) -> io::Result<()>;
}

/// The operations the results writer performs.
pub trait Storage: Send + Sync + std::fmt::Debug {
    /// Creates `path` (truncating it) for writing.
    fn create(&self, path: &Path) -> io::Result<Box<dyn StorageFile>>;
    /// Renames `from` to `to`, replacing `to`.
    fn rename(&self, from: &Path, to: &Path) -> io::Result<()>;
    /// fsync of a directory: its entries (renames into it) are durable.
    fn sync_dir(&self, dir: &Path) -> io::Result<()>;
    fn remove_file(&self, path: &Path) -> io::Result<()>;
    fn create_dir_all(&self, dir: &Path) -> io::Result<()>;
}

/// The real file system.
#[derive(Debug, Clone, Copy, Default)]
pub struct Disk;

struct DiskFile(File);

impl Write for DiskFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.0.flush()
    }
}

impl StorageFile for DiskFile {
    fn sync(&mut self) -> io::Result<()> {
        self.0.sync_all()
    }
}

impl Storage for Disk {
    fn create(&self, path: &Path) -> io::Result<Box<dyn StorageFile>> {
        Ok(Box::new(DiskFile(File::create(path)?)))
    }
    fn rename(&self, from: &Path, to: &Path) -> io::Result<()> {
        fs::rename(from, to)
    }
    fn sync_dir(&self, dir: &Path) -> io::Result<()> {
        // Opening a directory for fsync works on Unix; elsewhere the rename is as durable as
        // the platform makes it.
        #[cfg(unix)]
        {
            let d = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            File::open(d)?.sync_all()?;
        }
        #[cfg(not(unix))]
        let _ = dir;
        Ok(())
    }
    fn remove_file(&self, path: &Path) -> io::Result<()> {
        fs::remove_file(path)
    }
    fn create_dir_all(&self, dir: &Path) -> io::Result<()> {
        fs::create_dir_all(dir)
    }
}

/// The shared real file system, for options that hold a storage.
pub fn disk() -> Arc<dyn Storage> {
    Arc::new(Disk)
}

/// `NAME.tmp-PID` next to `path`: never matched by `*.parquet`, unique per process.
pub fn tmp_name(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}

/// Writes `path` atomically through `storage`: a temporary name, the content from `write`
/// (buffered), fsync, rename, fsync of the directory. Errors name the file.
pub fn write_atomic_with(
    storage: &dyn Storage,
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let tmp = tmp_name(path);
    let written = (|| -> io::Result<()> {
        let mut f = storage.create(&tmp)?;
        {
            let mut w = io::BufWriter::with_capacity(1 << 16, &mut f);
            write(&mut w)?;
            w.flush()?;
        }
        f.sync()
    })();
    if let Err(e) = written {
        let _ = storage.remove_file(&tmp);
        return Err(io::Error::new(
            e.kind(),
            format!("writing {}: {e}", tmp.display()),
        ));
    }
    if let Err(e) = storage.rename(&tmp, path) {
        let _ = storage.remove_file(&tmp);
        return Err(io::Error::new(
            e.kind(),
            format!("renaming {} to {}: {e}", tmp.display(), path.display()),
        ));
    }
    if let Some(parent) = path.parent() {
        storage.sync_dir(parent).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!(
                    "syncing directory {} after renaming {}: {e}",
                    parent.display(),
                    path.display()
                ),
            )
        })?;
    }
    Ok(())
}

/// Kinds of operation [`FaultyDisk`] counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Op {
    Create,
    /// One `write` call on a file (the writer buffers 64 KiB, so one per 64 KiB or less).
    Write,
    Sync,
    Rename,
    SyncDir,
}

/// What [`FaultyDisk`] does at its trigger.
#[derive(Debug, Clone, Copy)]
pub enum Fault {
    /// Fails the operation with this error kind (`Other` is reported as an I/O error,
    /// `StorageFull` as "No space left on device", `ReadOnlyFilesystem` as read-only); later
    /// operations succeed.
    Fail(io::ErrorKind),
    /// Fails this and every later operation, as if the machine lost power here: on disk,
    /// unsynced writes are garbled or cut short and undurable renames are undone.
    PowerLoss,
    /// Calls this instead of the operation (the CLI's test hook sends itself SIGKILL: the
    /// process dies between two file operations, with the page cache intact).
    Call(fn()),
}

/// When [`FaultyDisk`] triggers: the `nth` (0-based) operation of kind `op`, or of any kind.
#[derive(Debug, Clone, Copy)]
pub struct Trigger {
    pub op: Option<Op>,
    pub nth: u64,
    pub fault: Fault,
}

#[derive(Debug, Default)]
struct State {
    counts: HashMap<Op, u64>,
    total: u64,
    crashed: bool,
    triggered: bool,
    /// Files written since their last fsync, with their length when last synced.
    unsynced: HashMap<PathBuf, u64>,
    /// Renames not yet made durable: (from, to, the replaced file's bytes).
    renames: Vec<(PathBuf, PathBuf, Option<Vec<u8>>)>,
    /// Seed of the garbling.
    seed: u64,
}

/// A [`Storage`] over the real disk that injects one fault (see the module documentation).
#[derive(Debug)]
pub struct FaultyDisk {
    trigger: Option<Trigger>,
    state: Arc<Mutex<State>>,
}

fn simulated(kind: io::ErrorKind, what: &str) -> io::Error {
    let text = match kind {
        io::ErrorKind::StorageFull => "No space left on device (injected)".to_owned(),
        io::ErrorKind::ReadOnlyFilesystem => "Read-only file system (injected)".to_owned(),
        _ => format!("input/output error (injected at {what})"),
    };
    io::Error::new(kind, text)
}

impl Op {
    /// `create`, `write`, `sync`, `rename`, `sync-dir`.
    pub fn from_name(name: &str) -> Option<Op> {
        Some(match name {
            "create" => Op::Create,
            "write" => Op::Write,
            "sync" => Op::Sync,
            "rename" => Op::Rename,
            "sync-dir" => Op::SyncDir,
            _ => return None,
        })
    }
}

impl FaultyDisk {
    /// Counts operations, injects nothing.
    pub fn counting() -> FaultyDisk {
        FaultyDisk {
            trigger: None,
            state: Arc::default(),
        }
    }

    pub fn new(trigger: Trigger, seed: u64) -> FaultyDisk {
        let state = State {
            seed,
            ..State::default()
        };
        FaultyDisk {
            trigger: Some(trigger),
            state: Arc::new(Mutex::new(state)),
        }
    }

    /// Operations performed so far, per kind, and in all.
    pub fn counts(&self) -> (HashMap<Op, u64>, u64) {
        let s = self.state.lock().expect("not poisoned");
        (s.counts.clone(), s.total)
    }

    /// Whether the fault was injected.
    pub fn triggered(&self) -> bool {
        self.state.lock().expect("not poisoned").triggered
    }

    /// Counts `op`; the error to return instead of doing it, if any.
    fn check(&self, op: Op, path: &Path) -> io::Result<()> {
        let mut s = self.state.lock().expect("not poisoned");
        if s.crashed {
            return Err(io::Error::other(format!(
                "the machine is down (simulated power loss) at {op:?} {}",
                path.display()
            )));
        }
        let nth_of_kind = *s.counts.get(&op).unwrap_or(&0);
        let nth = s.total;
        *s.counts.entry(op).or_default() += 1;
        s.total += 1;
        let Some(t) = self.trigger else {
            return Ok(());
        };
        let hit = match t.op {
            Some(k) => k == op && nth_of_kind == t.nth,
            None => nth == t.nth,
        };
        if !hit || s.triggered {
            return Ok(());
        }
        s.triggered = true;
        match t.fault {
            Fault::Fail(kind) => Err(simulated(kind, &format!("{op:?} {}", path.display()))),
            Fault::Call(f) => {
                drop(s);
                f();
                Err(io::Error::other(format!(
                    "fault hook at {op:?} {}",
                    path.display()
                )))
            }
            Fault::PowerLoss => {
                s.crashed = true;
                lose_undurable(&mut s);
                Err(io::Error::other(format!(
                    "simulated power loss at {op:?} {}",
                    path.display()
                )))
            }
        }
    }
}

/// What a power loss leaves: unsynced content garbled or cut (alternately, by the seed), and
/// renames since the last directory fsync undone, newest first.
fn lose_undurable(s: &mut State) {
    let mut files: Vec<(PathBuf, u64)> = s.unsynced.drain().collect();
    files.sort();
    for (i, (path, synced_len)) in files.into_iter().enumerate() {
        let Ok(mut bytes) = fs::read(&path) else {
            continue;
        };
        if (s.seed + i as u64) % 2 == 0 {
            // Cut short: only what was synced survives, plus a torn tail.
            let keep =
                (synced_len as usize + (bytes.len() - synced_len as usize) / 3).min(bytes.len());
            bytes.truncate(keep);
        } else {
            // Garbled: the unsynced region is overwritten with other bytes.
            let mut x = s.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            for b in bytes.iter_mut().skip(synced_len as usize) {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                *b = x as u8;
            }
        }
        let _ = fs::write(&path, &bytes);
    }
    while let Some((from, to, old)) = s.renames.pop() {
        let _ = fs::rename(&to, &from);
        if let Some(old) = old {
            let _ = fs::write(&to, old);
        }
    }
}

struct FaultyFile {
    inner: File,
    path: PathBuf,
    /// Bytes written, and bytes made durable by the last sync.
    written: u64,
    synced: u64,
    state: Arc<Mutex<State>>,
    disk: FaultyDiskRef,
}

/// The parts of a [`FaultyDisk`] a file needs to count its own operations.
#[derive(Clone)]
struct FaultyDiskRef {
    trigger: Option<Trigger>,
    state: Arc<Mutex<State>>,
}

impl FaultyDiskRef {
    fn check(&self, op: Op, path: &Path) -> io::Result<()> {
        FaultyDisk {
            trigger: self.trigger,
            state: self.state.clone(),
        }
        .check(op, path)
    }
}

impl Write for FaultyFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.disk.check(Op::Write, &self.path)?;
        let n = self.inner.write(buf)?;
        self.written += n as u64;
        let mut s = self.state.lock().expect("not poisoned");
        s.unsynced.insert(self.path.clone(), self.synced);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl StorageFile for FaultyFile {
    fn sync(&mut self) -> io::Result<()> {
        self.disk.check(Op::Sync, &self.path)?;
        self.inner.sync_all()?;
        self.synced = self.written;
        self.state
            .lock()
            .expect("not poisoned")
            .unsynced
            .remove(&self.path);
        Ok(())
    }
}

impl Storage for FaultyDisk {
    fn create(&self, path: &Path) -> io::Result<Box<dyn StorageFile>> {
        self.check(Op::Create, path)?;
        let inner = File::create(path)?;
        self.state
            .lock()
            .expect("not poisoned")
            .unsynced
            .insert(path.to_owned(), 0);
        Ok(Box::new(FaultyFile {
            inner,
            path: path.to_owned(),
            written: 0,
            synced: 0,
            state: self.state.clone(),
            disk: FaultyDiskRef {
                trigger: self.trigger,
                state: self.state.clone(),
            },
        }))
    }

    fn rename(&self, from: &Path, to: &Path) -> io::Result<()> {
        self.check(Op::Rename, to)?;
        let old = fs::read(to).ok();
        fs::rename(from, to)?;
        let mut s = self.state.lock().expect("not poisoned");
        // The content travels with the rename (a file not synced stays not synced).
        if let Some(len) = s.unsynced.remove(from) {
            s.unsynced.insert(to.to_owned(), len);
        }
        s.renames.push((from.to_owned(), to.to_owned(), old));
        Ok(())
    }

    fn sync_dir(&self, dir: &Path) -> io::Result<()> {
        self.check(Op::SyncDir, dir)?;
        Disk.sync_dir(dir)?;
        self.state
            .lock()
            .expect("not poisoned")
            .renames
            .retain(|(_, to, _)| to.parent() != Some(dir));
        Ok(())
    }

    fn remove_file(&self, path: &Path) -> io::Result<()> {
        let mut s = self.state.lock().expect("not poisoned");
        if s.crashed {
            return Err(io::Error::other(
                "the machine is down (simulated power loss)",
            ));
        }
        s.unsynced.remove(path);
        drop(s);
        fs::remove_file(path)
    }

    fn create_dir_all(&self, dir: &Path) -> io::Result<()> {
        if self.state.lock().expect("not poisoned").crashed {
            return Err(io::Error::other(
                "the machine is down (simulated power loss)",
            ));
        }
        fs::create_dir_all(dir)
    }
}
