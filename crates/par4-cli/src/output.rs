//! An output folder that appears complete or not at all.
//!
//! Results are written into a hidden temporary folder next to the final one and renamed into
//! place by [`OutputDir::commit`]: a job that fails, is interrupted or panics halfway leaves no
//! folder that looks like a finished result, and an older result survives until the new one
//! is complete. Both renames stay within one parent folder, so they are atomic on one
//! filesystem.

use std::fs;
use std::path::{Component, Path, PathBuf};

use anyhow::{Context as _, anyhow, bail};

/// A folder being filled; it becomes `final_path` on [`OutputDir::commit`].
#[derive(Debug)]
pub struct OutputDir {
    final_path: PathBuf,
    temp: PathBuf,
    force: bool,
    committed: bool,
}

impl OutputDir {
    /// Starts a new output folder that will become `final_path`.
    ///
    /// An existing `final_path` is refused unless `force`; even then it is left untouched
    /// until [`Self::commit`]. The parent folder is created if needed.
    pub fn create(final_path: &Path, force: bool) -> anyhow::Result<Self> {
        let final_path = std::path::absolute(final_path)
            .with_context(|| format!("cannot resolve output folder {}", final_path.display()))?;
        let (Some(parent), Some(name)) = (final_path.parent(), final_path.file_name()) else {
            bail!("{}: not usable as an output folder", final_path.display());
        };
        if let Ok(meta) = fs::symlink_metadata(&final_path) {
            if !force {
                bail!(
                    "output folder {} already exists; pass --force to replace it",
                    final_path.display()
                );
            }
            if !meta.is_dir() {
                bail!(
                    "{} exists and is not a folder; refusing to replace it even with --force",
                    final_path.display()
                );
            }
        }
        fs::create_dir_all(parent)
            .with_context(|| format!("cannot create folder {}", parent.display()))?;
        let temp = parent.join(format!(
            ".{}.tmp-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        // `create_dir`, not `create_dir_all`: an existing temporary folder belongs to another
        // OutputDir of this process or to a crashed run, and neither may be written into.
        fs::create_dir(&temp).with_context(|| {
            format!(
                "cannot create the temporary output folder {} (if a crashed run left it, remove it)",
                temp.display()
            )
        })?;
        Ok(Self {
            final_path: final_path.clone(),
            temp,
            force,
            committed: false,
        })
    }

    /// The folder the results end up in.
    pub fn final_path(&self) -> &Path {
        &self.final_path
    }

    /// The temporary folder being filled, for writers that need a path of their own.
    #[allow(
        dead_code,
        reason = "for the run_* plug-ins, which are not written yet"
    )]
    pub fn temp_path(&self) -> &Path {
        &self.temp
    }

    /// The path inside the temporary folder of the relative file name `name` (which may hold
    /// sub-folders, created here), for writers that open files themselves.
    pub fn file_path(&self, name: &str) -> anyhow::Result<PathBuf> {
        let relative = Path::new(name);
        let plain = relative
            .components()
            .all(|c| matches!(c, Component::Normal(_)));
        if name.is_empty() || !plain {
            bail!("output file name {name:?} must be a relative path inside the output folder");
        }
        let path = self.temp.join(relative);
        if let Some(dir) = path.parent() {
            fs::create_dir_all(dir)
                .with_context(|| format!("cannot create folder {}", dir.display()))?;
        }
        Ok(path)
    }

    /// Writes the file `name` (relative, see [`Self::file_path`]) and returns its path.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> anyhow::Result<PathBuf> {
        let path = self.file_path(name)?;
        fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }

    /// Moves the folder into place and returns its final path.
    ///
    /// With `force`, an existing folder is renamed aside first and removed only once the new
    /// one is in place, so a failure at any step leaves either the old or the new result.
    pub fn commit(mut self) -> anyhow::Result<PathBuf> {
        let exists = fs::symlink_metadata(&self.final_path).is_ok();
        if exists && !self.force {
            bail!(
                "output folder {} appeared while the job ran; pass --force to replace it",
                self.final_path.display()
            );
        }
        if !exists {
            fs::rename(&self.temp, &self.final_path).with_context(|| {
                format!(
                    "cannot move {} to {}",
                    self.temp.display(),
                    self.final_path.display()
                )
            })?;
            self.committed = true;
            return Ok(self.final_path.clone());
        }
        let aside = self.temp.with_file_name(format!(
            ".{}.old-{}",
            self.final_path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            std::process::id()
        ));
        fs::rename(&self.final_path, &aside).with_context(|| {
            format!(
                "cannot move the old output folder {} aside",
                self.final_path.display()
            )
        })?;
        if let Err(e) = fs::rename(&self.temp, &self.final_path) {
            let restored = fs::rename(&aside, &self.final_path);
            let mut error = anyhow!(e).context(format!(
                "cannot move {} to {}",
                self.temp.display(),
                self.final_path.display()
            ));
            if let Err(r) = restored {
                error = error.context(format!(
                    "and the old folder could not be put back from {}: {r}",
                    aside.display()
                ));
            }
            return Err(error);
        }
        self.committed = true;
        if let Err(e) = fs::remove_dir_all(&aside) {
            tracing::warn!(
                "the new output is in place, but the old one could not be removed from {}: {e}",
                aside.display()
            );
        }
        Ok(self.final_path.clone())
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed
            && let Err(e) = fs::remove_dir_all(&self.temp)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(
                "cannot remove the temporary output folder {}: {e}",
                self.temp.display()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch() -> tempfile::TempDir {
        tempfile::tempdir().unwrap()
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn files_go_to_a_hidden_temporary_folder_until_commit() {
        let root = scratch();
        let final_path = root.path().join("result");
        let out = OutputDir::create(&final_path, false).unwrap();
        let temp_name = format!(".result.tmp-{}", std::process::id());
        assert_eq!(out.temp_path(), root.path().join(&temp_name));
        let written = out.write("sub/report.txt", "hello").unwrap();
        assert!(written.starts_with(out.temp_path()));
        assert!(!final_path.exists());
        assert_eq!(entries(root.path()), vec![temp_name]);

        let committed = out.commit().unwrap();
        assert_eq!(committed, final_path);
        assert_eq!(entries(root.path()), vec!["result".to_owned()]);
        let text = fs::read_to_string(final_path.join("sub/report.txt")).unwrap();
        assert_eq!(text, "hello");
    }

    #[test]
    fn an_existing_folder_is_refused_without_force() {
        let root = scratch();
        let final_path = root.path().join("result");
        fs::create_dir(&final_path).unwrap();
        fs::write(final_path.join("old.txt"), "old").unwrap();
        let e = OutputDir::create(&final_path, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("already exists") && e.contains("--force"), "{e}");
        assert_eq!(entries(root.path()), vec!["result".to_owned()]);
        assert_eq!(entries(&final_path), vec!["old.txt".to_owned()]);
    }

    #[test]
    fn force_replaces_the_old_folder_only_at_commit() {
        let root = scratch();
        let final_path = root.path().join("result");
        fs::create_dir(&final_path).unwrap();
        fs::write(final_path.join("old.txt"), "old").unwrap();
        let out = OutputDir::create(&final_path, true).unwrap();
        out.write("new.txt", "new").unwrap();
        assert_eq!(entries(&final_path), vec!["old.txt".to_owned()]);
        out.commit().unwrap();
        assert_eq!(entries(&final_path), vec!["new.txt".to_owned()]);
        // Neither the temporary folder nor the old one is left behind.
        assert_eq!(entries(root.path()), vec!["result".to_owned()]);
    }

    #[test]
    fn force_does_not_replace_a_file() {
        let root = scratch();
        let final_path = root.path().join("result");
        fs::write(&final_path, "a file").unwrap();
        let e = OutputDir::create(&final_path, true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a folder"), "{e}");
        assert_eq!(fs::read_to_string(&final_path).unwrap(), "a file");
    }

    #[test]
    fn dropping_without_commit_removes_the_temporary_folder() {
        let root = scratch();
        let final_path = root.path().join("result");
        fs::create_dir(&final_path).unwrap();
        fs::write(final_path.join("old.txt"), "old").unwrap();
        {
            let out = OutputDir::create(&final_path, true).unwrap();
            out.write("partial.txt", "half").unwrap();
        }
        assert_eq!(entries(root.path()), vec!["result".to_owned()]);
        assert_eq!(entries(&final_path), vec!["old.txt".to_owned()]);
    }

    #[test]
    fn a_folder_that_appears_during_the_job_is_not_overwritten() {
        let root = scratch();
        let final_path = root.path().join("result");
        let out = OutputDir::create(&final_path, false).unwrap();
        out.write("new.txt", "new").unwrap();
        fs::create_dir(&final_path).unwrap();
        let e = out.commit().unwrap_err().to_string();
        assert!(e.contains("appeared"), "{e}");
        assert!(entries(&final_path).is_empty());
        assert_eq!(entries(root.path()), vec!["result".to_owned()]);
    }

    #[test]
    fn names_outside_the_folder_are_refused() {
        let root = scratch();
        let out = OutputDir::create(&root.path().join("result"), false).unwrap();
        for bad in ["", "../escape.txt", "/etc/passwd", "a/../../b", "./x"] {
            assert!(out.write(bad, "x").is_err(), "{bad:?} was accepted");
        }
        assert!(!root.path().join("escape.txt").exists());
    }

    #[test]
    fn missing_parents_are_created() {
        let root = scratch();
        let final_path = root.path().join("a/b/result");
        let out = OutputDir::create(&final_path, false).unwrap();
        out.write("x.txt", "x").unwrap();
        out.commit().unwrap();
        assert!(final_path.join("x.txt").is_file());
    }
}
