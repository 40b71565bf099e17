//! The workspace's one atomic file write: every output of pih (dataset files, checkpoints,
//! weights, manifests, reports) goes through [`write_atomic`].

use std::collections::hash_map::DefaultHasher;
use std::fs;
use std::hash::{Hash, Hasher};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::error::DataError;

/// Writers of the same path in this process take the same stripe, so they never share a
/// temporary file; writers of different paths rarely wait for each other.
static STRIPES: [Mutex<()>; 64] = [const { Mutex::new(()) }; 64];

/// Writes `bytes` to `path` atomically: a temporary file in the same folder
/// (`.NAME.tmp-PID`) is written and fsynced, renamed over `path`, and the folder is fsynced
/// (best effort: not every filesystem supports it). A crash leaves the old file or the new
/// one, never a torn one; on an error the temporary file is removed and `path` is untouched.
/// Concurrent writers of one path, in threads of this process or in other processes, each
/// use a temporary file of their own.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let mut hasher = DefaultHasher::new();
    path.hash(&mut hasher);
    let stripe = &STRIPES[(hasher.finish() % STRIPES.len() as u64) as usize];
    // A poisoned stripe only means another writer panicked; the lock guards no data.
    let _guard = stripe.lock().unwrap_or_else(|e| e.into_inner());
    let result = (|| {
        let mut f = fs::File::create(&tmp).map_err(|e| DataError::io(&tmp, e))?;
        f.write_all(bytes).map_err(|e| DataError::io(&tmp, e))?;
        f.sync_all().map_err(|e| DataError::io(&tmp, e))?;
        drop(f);
        fs::rename(&tmp, path).map_err(|e| DataError::io(path, e))?;
        if let Ok(d) = fs::File::open(&dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Removes `path`; a file that is not there is no error.
pub fn remove_file_if_exists(path: &Path) -> Result<(), DataError> {
    match fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(DataError::io(path, e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"new");
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn threads_writing_one_file_never_tear_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shared.bin");
        std::thread::scope(|s| {
            for t in 0..8u8 {
                let path = path.clone();
                s.spawn(move || {
                    for _ in 0..20 {
                        write_atomic(&path, &[t; 4096]).unwrap();
                    }
                });
            }
        });
        let bytes = fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 4096);
        assert!(bytes.iter().all(|&b| b == bytes[0]), "a torn file");
    }

    #[test]
    fn an_unwritable_folder_is_an_error_naming_the_file() {
        let err = write_atomic(Path::new("/nonexistent-pih-dir/x.json"), b"x").unwrap_err();
        assert!(err.to_string().contains("x.json"), "{err}");
    }
}
