//! The path policy of a scan (docs/format.md, "Paths"): the files scan.json names are
//! relative paths inside the scan folder. Absolute paths, `..` and symbolic links are
//! refused unless the user allows paths outside the scan (`--allow-outside-paths`),
//! so a scan from elsewhere cannot make lumifit read `/etc/passwd` as a photograph; a
//! path that exists but is not a regular file (a folder, a FIFO, a device) is refused
//! with what it is, not reported as missing.

use std::path::{Component, Path, PathBuf};

use crate::io::error::ScanError;

/// How scan-relative paths are resolved.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PathPolicy {
    /// Accept absolute paths, `..` and symbolic links (off by default).
    pub allow_outside: bool,
}

/// Where an output set keeps the file it makes from the scan image named `name` (its path
/// as scan.json gives it): the same path where it is a plain relative one, else — an
/// absolute path or one with `..`, allowed by `--allow-outside-paths` — its normal
/// components under `outside/`. Joined naively, `/data/cam01.exr` would put a rendering
/// on the photograph it was made from.
pub fn inside_output(name: &str) -> PathBuf {
    let path = Path::new(name);
    let plain = path
        .components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if plain {
        return path.to_path_buf();
    }
    let mut inside = PathBuf::from("outside");
    for c in path.components() {
        match c {
            Component::Normal(part) => inside.push(part),
            Component::ParentDir => inside.push("up"),
            Component::RootDir | Component::Prefix(_) | Component::CurDir => {}
        }
    }
    inside
}

/// What a path that exists but is not a regular file is.
pub fn special_kind(meta: &std::fs::Metadata) -> Option<&'static str> {
    let t = meta.file_type();
    if t.is_file() {
        return None;
    }
    if t.is_dir() {
        return Some("a folder");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("a FIFO (named pipe)");
        }
        if t.is_socket() {
            return Some("a socket");
        }
        if t.is_block_device() || t.is_char_device() {
            return Some("a device");
        }
    }
    Some("not a regular file")
}

/// Check that `path` is a regular file (following links), naming `what` it is for.
pub fn regular_file(path: &Path, what: &str) -> Result<(), ScanError> {
    match std::fs::metadata(path) {
        Ok(meta) => match special_kind(&meta) {
            None => Ok(()),
            Some(kind) => Err(ScanError::Invalid {
                path: path.to_path_buf(),
                problem: format!("the {what} is {kind}, not a regular file"),
            }),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(ScanError::MissingFile {
            path: path.to_path_buf(),
            what: what.into(),
        }),
        Err(source) => Err(ScanError::Io {
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// Resolve `relative` (as written in scan.json at `json_path`) against the scan folder
/// `dir` under `policy`, and check it is an existing regular file.
pub fn scan_file(
    dir: &Path,
    relative: &str,
    what: &str,
    json_path: &Path,
    policy: PathPolicy,
) -> Result<PathBuf, ScanError> {
    let path = dir.join(relative);
    if !policy.allow_outside {
        let refuse = |why: &str| {
            ScanError::Invalid {
            path: json_path.to_path_buf(),
            problem: format!(
                "{what} \"{relative}\" {why}; scan paths must be relative and inside the scan folder \
                 (pass --allow-outside-paths to read it anyway)"
            ),
        }
        };
        let rel = Path::new(relative);
        if rel.is_absolute() || rel.has_root() {
            return Err(refuse("is an absolute path"));
        }
        if rel
            .components()
            .any(|c| matches!(c, Component::ParentDir | Component::Prefix(_)))
        {
            return Err(refuse("goes up with .."));
        }
        // Every component below the scan folder must be a real folder or file.
        let mut at = dir.to_path_buf();
        for c in rel.components() {
            at.push(c);
            if let Ok(meta) = std::fs::symlink_metadata(&at) {
                if meta.file_type().is_symlink() {
                    return Err(refuse(&format!(
                        "goes through the symbolic link {}",
                        at.display()
                    )));
                }
            }
        }
    }
    regular_file(&path, what)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    #[test]
    fn outputs_of_images_outside_the_scan_stay_inside_the_output_set() {
        use super::inside_output;
        use std::path::PathBuf;
        assert_eq!(inside_output("images/a.exr"), PathBuf::from("images/a.exr"));
        assert_eq!(
            inside_output("/work/scan/images/a.exr"),
            PathBuf::from("outside/work/scan/images/a.exr")
        );
        assert_eq!(
            inside_output("../other/a.exr"),
            PathBuf::from("outside/up/other/a.exr")
        );
        for name in ["/a.exr", "../../a.exr", "images/../../a.exr"] {
            let p = inside_output(name);
            assert!(
                p.is_relative()
                    && p.components()
                        .all(|c| matches!(c, std::path::Component::Normal(_))),
                "{name}: {p:?}"
            );
        }
    }

    use super::*;

    #[test]
    fn outside_paths_links_and_special_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("a.exr"), b"x").unwrap();
        let json = d.join("scan.json");
        let strict = PathPolicy::default();
        assert!(scan_file(d, "a.exr", "image", &json, strict).is_ok());
        for bad in ["/etc/passwd", "../a.exr", "x/../../a.exr"] {
            let e = scan_file(d, bad, "image", &json, strict).unwrap_err();
            assert!(e.to_string().contains("--allow-outside-paths"), "{e}");
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(d.join("a.exr"), d.join("l.exr")).unwrap();
            let e = scan_file(d, "l.exr", "image", &json, strict).unwrap_err();
            assert!(e.to_string().contains("symbolic link"), "{e}");
            let open = PathPolicy {
                allow_outside: true,
            };
            assert!(scan_file(d, "l.exr", "image", &json, open).is_ok());
            let fifo = d.join("p.exr");
            let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
            // SAFETY: a valid path; mkfifo only creates the node.
            assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
            let e = scan_file(d, "p.exr", "image", &json, strict).unwrap_err();
            assert!(e.to_string().contains("FIFO"), "{e}");
        }
        std::fs::create_dir(d.join("f.exr")).unwrap();
        let e = scan_file(d, "f.exr", "image", &json, strict).unwrap_err();
        assert!(e.to_string().contains("a folder"), "{e}");
        let e = scan_file(d, "none.exr", "image", &json, strict).unwrap_err();
        assert!(matches!(e, ScanError::MissingFile { .. }), "{e}");
    }
}
