//! Session-file arguments: a path as given, or a glob pattern (`'sessions/*.mcap'`, quoted
//! so that the shell leaves it alone, or where no shell expands it) expanded here, its
//! matches in sorted order. And the one rule for every file a command writes: its folder
//! must exist, and an existing file is replaced only with `--force` (both refused as bad
//! input, exit 2, before anything is done); small files are written whole or not at all.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// The folder `path` goes into (`.` for a bare file name).
fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Check that `path` may be written: its folder exists, it is not a folder, and it does
/// not exist unless `force` (`flag` names the option, e.g. `--out`).
pub fn check_output(path: &Path, force: bool, flag: &str) -> anyhow::Result<()> {
    let dir = folder_of(path);
    if !dir.is_dir() {
        bail!(
            "{flag} {}: the output folder {} does not exist",
            path.display(),
            dir.display()
        );
    }
    if path.is_dir() {
        bail!("{flag} {}: is a folder, not a file", path.display());
    }
    if path.exists() && !force {
        bail!(
            "{flag} {}: the file exists (use --force to overwrite it)",
            path.display()
        );
    }
    Ok(())
}

/// An output folder: created if missing, when the folder it goes into exists (a typo in
/// a parent is refused, not created); an existing file of that name is refused.
pub fn output_folder(dir: &Path, flag: &str) -> anyhow::Result<()> {
    if dir.is_dir() {
        return Ok(());
    }
    if dir.exists() {
        bail!("{flag} {}: is a file, not a folder", dir.display());
    }
    let parent = folder_of(dir);
    if !parent.is_dir() {
        bail!(
            "{flag} {}: the folder {} it goes into does not exist",
            dir.display(),
            parent.display()
        );
    }
    std::fs::create_dir(dir).with_context(|| format!("creating output folder {}", dir.display()))
}

/// Refuse the `outputs` of a command that exist already, unless `force`: every one named.
pub fn check_outputs(outputs: &[PathBuf], force: bool) -> anyhow::Result<()> {
    if force {
        return Ok(());
    }
    let existing: Vec<String> = outputs
        .iter()
        .filter(|p| p.exists())
        .map(|p| p.display().to_string())
        .collect();
    if !existing.is_empty() {
        bail!(
            "{} exist{} (use --force to overwrite)",
            existing.join(", "),
            if existing.len() == 1 { "s" } else { "" }
        );
    }
    Ok(())
}

/// A temporary name for `path` in its own folder (a rename into place is atomic).
pub fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or("output".into(), |n| n.to_string_lossy().into_owned());
    folder_of(path).join(format!(".{name}.partial-{}", std::process::id()))
}

/// Write `bytes` to `path` whole or not at all: a temporary in the same folder, renamed
/// into place when complete (removed if the process is interrupted meanwhile).
pub fn write_whole(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = temporary(path);
    crate::interrupt::register(&tmp);
    let r = std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .with_context(|| format!("writing {}", path.display()));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    crate::interrupt::unregister(&tmp);
    r
}

/// The files `args` name: each existing path as it is; a pattern with `*`, `?` or `[` that
/// is not an existing path, expanded (an error when nothing matches); anything else as it
/// is (opening it then says what is wrong).
pub fn expand(args: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::with_capacity(args.len());
    for a in args {
        let text = a.to_string_lossy();
        if a.exists() || !text.contains(['*', '?', '[']) {
            files.push(a.clone());
            continue;
        }
        let mut matches = glob::glob(&text)
            .with_context(|| format!("{text}: not a valid file pattern"))?
            .collect::<Result<Vec<_>, _>>()
            .with_context(|| format!("{text}: reading the folders it names"))?;
        if matches.is_empty() {
            bail!("{text}: no file matches this pattern");
        }
        matches.sort();
        files.extend(matches);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_expand_sorted_and_plain_paths_stay() {
        let d = std::env::temp_dir().join(format!("flexlab-files-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        for f in ["b.mcap", "a.mcap", "c.txt"] {
            std::fs::write(d.join(f), b"").unwrap();
        }
        let got = expand(&[d.join("*.mcap"), d.join("c.txt"), d.join("missing.mcap")]).unwrap();
        assert_eq!(
            got,
            vec![
                d.join("a.mcap"),
                d.join("b.mcap"),
                d.join("c.txt"),
                d.join("missing.mcap")
            ]
        );
        let e = expand(&[d.join("*.parquet")]).unwrap_err().to_string();
        assert!(e.contains("no file matches"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn outputs_need_their_folder_and_force_to_overwrite() {
        let d = std::env::temp_dir().join(format!("flexlab-outputs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let f = d.join("p.toml");
        check_output(&f, false, "-o").unwrap();
        write_whole(&f, b"a").unwrap();
        let e = check_output(&f, false, "-o").unwrap_err().to_string();
        assert!(e.contains("--force"), "{e}");
        check_output(&f, true, "-o").unwrap();
        let e = check_output(&d.join("no/p.toml"), true, "-o")
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not exist") && e.contains("no"), "{e}");
        assert!(output_folder(&d.join("a/b"), "--out").is_err());
        output_folder(&d.join("a"), "--out").unwrap();
        assert!(d.join("a").is_dir());
        assert!(check_outputs(std::slice::from_ref(&f), false).is_err());
        check_outputs(std::slice::from_ref(&f), true).unwrap();
        assert_eq!(std::fs::read(&f).unwrap(), b"a");
        let left: Vec<_> = std::fs::read_dir(&d).unwrap().collect();
        assert_eq!(left.len(), 2, "no temporary left: {left:?}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
