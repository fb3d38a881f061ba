//! File access of the CLI: reading models, writing outputs atomically and never over a
//! user's file without `--force`.

use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::Path;

/// Read a file as UTF-8 text; `what` says what kind of file it is, for messages.
pub fn read_text_of(path: &Path, what: &str) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read `{}`", path.display()))?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        anyhow::anyhow!(
            "`{}` is not UTF-8 text (invalid byte at offset {at}); {what} are plain UTF-8 text\n  hint: convert it, e.g. `iconv -f latin1 -t utf-8`",
            path.display()
        )
    })
}

/// Check before any work that `path` may be written: it does not exist (or `force`), and
/// its folder exists.
pub fn check_output(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!("`{}` exists; pass --force to overwrite it", path.display());
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!(
            "folder `{}` (for `{}`) does not exist",
            dir.display(),
            path.display()
        );
    }
    Ok(())
}

/// Read a model file as UTF-8 text.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read `{}`", path.display()))?;
    String::from_utf8(bytes).map_err(|e| {
        anyhow::anyhow!(
            "`{}` is not UTF-8 text (invalid byte at offset {}); model files are plain text",
            path.display(),
            e.utf8_error().valid_up_to()
        )
    })
}

/// Write `data` to `path` through a temporary file in the same folder and a rename, so a
/// failed run leaves no half-written file. An existing file is kept unless `force`.
pub fn write_atomic(path: &Path, data: &[u8], force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!("`{}` exists; pass --force to overwrite it", path.display());
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!("folder `{}` does not exist", dir.display());
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot create `{}`", tmp.display()))?;
        f.write_all(data)
            .with_context(|| format!("cannot write `{}`", tmp.display()))?;
        f.sync_all().ok();
        std::fs::rename(&tmp, path)
            .with_context(|| format!("cannot rename to `{}`", path.display()))?;
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
