//! File access of the CLI: reading inputs, and writing outputs so that a user's file is
//! never lost or clobbered.
//!
//! The rules (docs/reliability.md, "Files"):
//!
//! - Only regular files are written or replaced. A device, FIFO, folder or symbolic link at
//!   an output path is refused, with or without `--force` (`--out /dev/null --force` as
//!   root would otherwise replace the device node with a regular file).
//! - Without `--force` an existing file is never replaced, even by a second `bgfdi` process
//!   racing for the same new path: the finished temporary is published with a hard link,
//!   which fails if the name exists, instead of a rename, which would replace it.
//! - Every output is written to a temporary in the same folder and published when it is
//!   complete, so a failed run leaves no half-written file. The temporaries of the process
//!   are registered, and SIGINT, SIGTERM and SIGHUP remove them before the process exits
//!   ([`install_signal_cleanup`]).
//! - Two outputs of one command, or an output and an input, may not be the same file
//!   ([`check_distinct`]), checked before any work.
//! - Messages name the user's path, never the temporary.

use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Temporaries (files and folders) this process has created and not yet published.
static TEMPORARIES: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn register(p: &Path) {
    if let Ok(mut t) = TEMPORARIES.lock() {
        t.push(p.to_path_buf());
    }
}

fn unregister(p: &Path) {
    if let Ok(mut t) = TEMPORARIES.lock() {
        t.retain(|x| x != p);
    }
}

/// Remove every registered temporary (files and folders).
fn remove_temporaries() {
    // A signal may arrive while a thread holds the lock: never wait for it.
    if let Ok(t) = TEMPORARIES.try_lock() {
        for p in t.iter() {
            if p.is_dir() {
                let _ = std::fs::remove_dir_all(p);
            } else {
                let _ = std::fs::remove_file(p);
            }
        }
    }
}

/// On SIGINT, SIGTERM or SIGHUP: remove this process's temporaries, say so, and exit with
/// the shell's status for the signal (128 + its number). Published outputs are complete
/// files; nothing half-written stays behind.
pub fn install_signal_cleanup() {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP]) else {
        return;
    };
    std::thread::spawn(move || {
        if let Some(sig) = signals.forever().next() {
            remove_temporaries();
            eprintln!("bgfdi: stopped by signal {sig}; no output was left half-written");
            std::process::exit(128 + sig);
        }
    });
}

/// Read a file as UTF-8 text; `what` says what kind of file it is, for messages
/// ("model files", "thresholds files", ...). Reading stops after [`MAX_INPUT_BYTES`]:
/// pipes and `/dev/stdin` work, `/dev/zero` is refused instead of filling memory.
pub fn read_text_of(path: &Path, what: &str) -> Result<String> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        anyhow::anyhow!(
            "`{}` is not UTF-8 text (invalid byte at offset {at}); {what} are plain UTF-8 text\n  hint: convert it, e.g. `iconv -f latin1 -t utf-8`",
            path.display()
        )
    })
}

/// Read a file's bytes with the rules of [`read_text_of`] (at most [`MAX_INPUT_BYTES`], a
/// FIFO without a writer refused).
pub fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    use std::io::Read;
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    // Opened non-blocking, so that a FIFO nothing writes to does not block the open
    // forever; reads are blocking again (a pipe's writer is waited for).
    let f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .with_context(|| format!("cannot read `{}`", path.display()))?;
    let is_fifo = f
        .metadata()
        .map(|m| m.file_type().is_fifo())
        .unwrap_or(false);
    {
        use std::os::fd::AsRawFd;
        let fd = f.as_raw_fd();
        // SAFETY: fcntl on a file descriptor this function owns; only its status flags
        // change.
        unsafe {
            let flags = libc::fcntl(fd, libc::F_GETFL);
            if flags >= 0 {
                libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK);
            }
        }
    }
    let mut bytes = Vec::new();
    f.take(MAX_INPUT_BYTES + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("cannot read `{}`", path.display()))?;
    if bytes.is_empty() && is_fifo {
        bail!(
            "`{}` is a FIFO (named pipe) that nothing writes to: no data to read",
            path.display()
        );
    }
    if bytes.len() as u64 > MAX_INPUT_BYTES {
        bail!(
            "`{}` is longer than {} MiB, the most bgfdi reads from one input file\n  hint: split the record, or check that this is the file you meant",
            path.display(),
            MAX_INPUT_BYTES >> 20
        );
    }
    Ok(bytes)
}

/// Read a model file as UTF-8 text.
pub fn read_text(path: &Path) -> Result<String> {
    read_text_of(path, "model files")
}

/// The most bytes read from one input file (a model, a measurement record, a thresholds
/// file): 512 MiB, about 10 million rows of a five-sensor record. Longer records are
/// refused rather than read into memory whole (streaming input is not built yet).
pub const MAX_INPUT_BYTES: u64 = 512 << 20;

fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        "a folder"
    } else if t.is_symlink() {
        "a symbolic link"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_fifo() {
        "a FIFO (named pipe)"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_file() {
        "a regular file"
    } else {
        "not a regular file"
    }
}

/// The folder an output goes to (`.` for a bare file name).
fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Check before any work that `path` may be written: nothing is there (or, with `force`, a
/// regular file is), and its folder exists. A device, FIFO, folder or symbolic link is
/// refused even with `force`.
pub fn check_output(path: &Path, force: bool) -> Result<()> {
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_file() {
            bail!(
                "`{}` is {}: bgfdi only creates or replaces regular files, even with --force\n  hint: {}",
                path.display(),
                kind_of(&meta),
                if meta.file_type().is_symlink() {
                    "give the link's target path itself"
                } else {
                    "write to a regular file and copy it where it must go"
                }
            );
        }
        if !force {
            bail!("`{}` exists; pass --force to overwrite it", path.display());
        }
    }
    let dir = folder_of(path);
    if !dir.is_dir() {
        bail!(
            "folder `{}` (for `{}`) does not exist",
            dir.display(),
            path.display()
        );
    }
    Ok(())
}

/// One path as a comparable absolute path: the folder canonicalised where it exists (so
/// `./a.csv`, `a.csv` and `../x/a.csv` from `x/` compare equal), then the file name.
fn identity(path: &Path) -> PathBuf {
    let dir = folder_of(path);
    let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
    match path.file_name() {
        Some(n) => dir.join(n),
        None => dir,
    }
}

/// Refuse before any work when two paths of one command name the same file: two outputs
/// (`--out a.svg --plot a.svg`: the second would replace the first), or an output and an
/// input (`--out run.csv` over `--measurements run.csv`). Each entry is the option (or
/// role) and its path.
pub fn check_distinct(paths: &[(&str, &Path)]) -> Result<()> {
    let ids: Vec<PathBuf> = paths.iter().map(|(_, p)| identity(p)).collect();
    for i in 0..paths.len() {
        for j in i + 1..paths.len() {
            let same_inode = match (std::fs::metadata(paths[i].1), std::fs::metadata(paths[j].1)) {
                (Ok(a), Ok(b)) => {
                    use std::os::unix::fs::MetadataExt;
                    a.dev() == b.dev() && a.ino() == b.ino()
                }
                _ => false,
            };
            if ids[i] == ids[j] || same_inode {
                bail!(
                    "{} and {} name the same file `{}`: give each its own path",
                    paths[i].0,
                    paths[j].0,
                    paths[j].1.display()
                );
            }
        }
    }
    Ok(())
}

/// A new, exclusively created temporary beside `path`: `.NAME.PID.N.tmp`.
fn create_temporary(path: &Path) -> Result<(PathBuf, std::fs::File)> {
    let dir = folder_of(path);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    for n in 0..1000 {
        let tmp = dir.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => {
                register(&tmp);
                return Ok((tmp, f));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot write `{}`", path.display())),
        }
    }
    bail!(
        "cannot write `{}`: no free temporary name in `{}`",
        path.display(),
        dir.display()
    )
}

/// Publish a finished temporary as `path`. Without `force` a hard link, which fails when
/// `path` exists (also when another process created it since [`check_output`]); with
/// `force` a rename, after checking that what it replaces is a regular file.
fn publish(tmp: &Path, path: &Path, force: bool) -> Result<()> {
    if force {
        check_output(path, true)?;
        std::fs::rename(tmp, path).with_context(|| format!("cannot write `{}`", path.display()))
    } else {
        match std::fs::hard_link(tmp, path) {
            Ok(()) => {
                let _ = std::fs::remove_file(tmp);
                Ok(())
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                bail!(
                    "`{}` exists (it appeared while bgfdi was working); pass --force to overwrite it",
                    path.display()
                )
            }
            // A file system without hard links (some network and FAT mounts): refuse rather
            // than fall back to a rename that could replace a file created meanwhile.
            Err(e) => Err(e).with_context(|| {
                format!(
                    "cannot write `{}` without replacing a file created meanwhile (the folder's file system refused a hard link)\n  hint: write to another folder, or pass --force",
                    path.display()
                )
            }),
        }
    }
}

/// Write `data` to `path` through a temporary file in the same folder, published when
/// complete, so a failed or interrupted run leaves no half-written file. An existing file
/// is kept unless `force`; only regular files are replaced.
pub fn write_atomic(path: &Path, data: &[u8], force: bool) -> Result<()> {
    write_atomic_with(path, force, &mut |w| w.write_all(data))
}

/// [`write_atomic`] of what `write` produces, streamed into the temporary through a 64 KiB
/// buffer (so a long table is never held in memory as text; larger writes go past it). The temporary is flushed and
/// synced to disk (`fsync`) before it is published: a failed sync is an error, and the
/// file is not published.
pub fn write_atomic_with(
    path: &Path,
    force: bool,
    write: &mut dyn FnMut(&mut (dyn Write + Send)) -> std::io::Result<()>,
) -> Result<()> {
    check_output(path, force)?;
    let (tmp, f) = create_temporary(path)?;
    let result = (|| -> Result<()> {
        let mut w = std::io::BufWriter::with_capacity(64 << 10, f);
        write(&mut w)
            .and_then(|()| w.flush())
            .with_context(|| format!("cannot write `{}`", path.display()))?;
        let f = w
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("cannot write `{}`", path.display()))?;
        f.sync_all().with_context(|| {
            format!(
                "cannot write `{}`: syncing it to disk failed",
                path.display()
            )
        })?;
        drop(f);
        publish(&tmp, path, force)
    })();
    let _ = std::fs::remove_file(&tmp);
    unregister(&tmp);
    result
}

/// A report folder under construction: files are written into a temporary folder beside
/// the destination and moved into place by [`StagedFolder::commit`], so an interrupted or
/// failed run leaves neither a half-built folder nor half-replaced files. Files of the
/// destination that the report does not write are kept.
pub struct StagedFolder {
    dest: PathBuf,
    tmp: PathBuf,
    force: bool,
    names: Vec<String>,
}

impl StagedFolder {
    /// Stage a report for folder `dest`, whose files `names` it will write. Refuses before
    /// any work if `dest` is not a folder, or if one of `names` exists there without
    /// `force` or is not a regular file.
    pub fn new(dest: &Path, names: &[String], force: bool) -> Result<StagedFolder> {
        if let Ok(meta) = std::fs::symlink_metadata(dest) {
            if !meta.is_dir() {
                bail!(
                    "`{}` is {}, not a folder: the report is a folder of files",
                    dest.display(),
                    kind_of(&meta)
                );
            }
            for n in names {
                check_output(&dest.join(n), force).map_err(|e| {
                    if force {
                        e
                    } else {
                        anyhow::anyhow!(
                            "`{}` exists; pass --force to replace the report's files (other files in `{}` are kept)",
                            dest.join(n).display(),
                            dest.display()
                        )
                    }
                })?;
            }
        }
        let parent = folder_of(dest);
        if !parent.is_dir() {
            bail!(
                "folder `{}` (for `{}`) does not exist",
                parent.display(),
                dest.display()
            );
        }
        let base = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "report".into());
        let tmp = parent.join(format!(".{base}.{}.tmp", std::process::id()));
        std::fs::create_dir(&tmp)
            .with_context(|| format!("cannot create the report folder `{}`", dest.display()))?;
        register(&tmp);
        Ok(StagedFolder {
            dest: dest.to_path_buf(),
            tmp,
            force,
            names: names.to_vec(),
        })
    }

    /// Write one of the report's files into the staging folder.
    pub fn write(&self, name: &str, data: &[u8]) -> Result<()> {
        debug_assert!(self.names.iter().any(|n| n == name), "{name} not declared");
        std::fs::write(self.tmp.join(name), data)
            .with_context(|| format!("cannot write `{}`", self.dest.join(name).display()))
    }

    /// Move the report into place: the whole staging folder is renamed to the destination
    /// when that does not exist; else each file is published into it (by name, the
    /// destination's other files kept).
    pub fn commit(self) -> Result<()> {
        let result = if !self.dest.exists() {
            std::fs::rename(&self.tmp, &self.dest)
                .with_context(|| format!("cannot create `{}`", self.dest.display()))
        } else {
            self.names.iter().try_for_each(|n| {
                let staged = self.tmp.join(n);
                if staged.exists() {
                    publish(&staged, &self.dest.join(n), self.force)
                } else {
                    Ok(())
                }
            })
        };
        let _ = std::fs::remove_dir_all(&self.tmp);
        unregister(&self.tmp);
        result
    }
}

impl Drop for StagedFolder {
    fn drop(&mut self) {
        // Not committed (an error on the way): remove the staging folder.
        if self.tmp.exists() {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
        unregister(&self.tmp);
    }
}
