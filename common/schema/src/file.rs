//! Replacing a file so that a kill or a crash leaves the old bytes or the new ones, never
//! half of either. Checkpoints, resume states and actor snapshots all go through here.

use std::path::{Path, PathBuf};

/// Writes `bytes` beside `path` (as `<name>.partial`) and renames the result over `path`.
/// Creates the parent folder when it is missing. The guard is against a killed process:
/// the bytes are not synced to disk, so a power cut right after may still lose them.
pub fn replace_file(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let partial = partial_path(path);
    std::fs::write(&partial, bytes)?;
    std::fs::rename(&partial, path)
}

/// `<name>.partial` beside `path`: the whole name is kept, so `a.state` and `a.ckpt`
/// in one folder never share a temporary file.
fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".partial");
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replaced_file_holds_the_new_bytes_and_leaves_no_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("deeper/a.state");
        replace_file(&path, b"first").unwrap();
        replace_file(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let names: Vec<_> =
            std::fs::read_dir(path.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.state")]);
    }

    #[test]
    fn files_with_one_stem_get_their_own_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        assert_ne!(partial_path(&dir.path().join("a.state")), partial_path(&dir.path().join("a.ckpt")));
    }

    #[test]
    fn a_failed_replace_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.state");
        replace_file(&path, b"kept").unwrap();
        // A folder where the partial file should go makes the write fail before the rename.
        std::fs::create_dir(partial_path(&path)).unwrap();
        assert!(replace_file(&path, b"lost").is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"kept");
    }
}
