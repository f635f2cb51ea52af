//! Reading the data files that path attributes name (meshes, B-spline volumes, tables):
//! only regular files, and none larger than a limit, so that `/dev/zero`, a FIFO or a
//! directory is refused with a message instead of blocking or filling memory.

use std::io::Read;
use std::path::Path;

/// The largest data file an operator reads: 1 GiB.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// The bytes of the regular file `path`, at most `limit` of them. The message of the
/// error names the file and says what was wrong.
pub fn read_bytes(path: &Path, limit: u64) -> Result<Vec<u8>, String> {
    let shown = path.display();
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot read `{shown}`: {e}"))?;
    if meta.is_dir() {
        return Err(format!("cannot read `{shown}`: it is a directory"));
    }
    if !meta.is_file() {
        return Err(format!(
            "cannot read `{shown}`: it is not a regular file (a device, FIFO or socket)"
        ));
    }
    if meta.len() > limit {
        return Err(format!(
            "cannot read `{shown}`: it has {} bytes, over the limit of {limit}",
            meta.len()
        ));
    }
    let f = std::fs::File::open(path).map_err(|e| format!("cannot read `{shown}`: {e}"))?;
    let mut bytes = Vec::new();
    bytes
        .try_reserve(meta.len() as usize)
        .map_err(|_| format!("cannot read `{shown}`: out of memory"))?;
    f.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read `{shown}`: {e}"))?;
    if bytes.len() as u64 > limit {
        return Err(format!(
            "cannot read `{shown}`: it grew past the limit of {limit} bytes while read"
        ));
    }
    Ok(bytes)
}

/// The text of the regular file `path` (UTF-8), at most [`MAX_FILE_BYTES`] long.
pub fn read_text(path: &Path) -> Result<String, String> {
    let bytes = read_bytes(path, MAX_FILE_BYTES)?;
    String::from_utf8(bytes).map_err(|e| {
        format!(
            "`{}` is not UTF-8 text (invalid byte at offset {})",
            path.display(),
            e.utf8_error().valid_up_to()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_directories_and_large_files_are_refused() {
        let e = read_text(Path::new("/dev/zero")).unwrap_err();
        assert!(e.contains("not a regular file"), "{e}");
        let e = read_text(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap_err();
        assert!(e.contains("directory"), "{e}");
        let p = std::env::temp_dir().join(format!("eel-io-{}.txt", std::process::id()));
        std::fs::write(&p, "0123456789").unwrap();
        let e = read_bytes(&p, 4).unwrap_err();
        assert!(e.contains("over the limit of 4"), "{e}");
        assert_eq!(read_text(&p).unwrap(), "0123456789");
        std::fs::remove_file(&p).unwrap();
    }
}
