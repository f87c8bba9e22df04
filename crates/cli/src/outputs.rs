//! The outputs of a command as one transaction (`docs/reliability.md`): every output name is
//! checked before any work (its place, no two naming one file, none naming an input by path or
//! by file identity), each output is written whole to a temporary file, and all are renamed
//! into place only once every one of them is written.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use sampar_core::output::{file_identity, resolve_output, OutputTarget, Staged};
use sampar_core::text::shown;

use crate::{CliError, VolumeArgs};

/// The files a command reads: what it must never write over.
pub(crate) struct Inputs {
    /// What each is (for messages), its path and its identity (device and inode).
    files: Vec<(&'static str, PathBuf, (u64, u64))>,
}

impl Inputs {
    /// The files `volume` (and a `--tf` file, if `tf` names one) will read: the volume file, a
    /// NRRD header's detached data file, every file of a DICOM folder (the series of a file
    /// named is read from its folder), and the transfer function file.
    pub(crate) fn of(volume: &VolumeArgs, tf: Option<&str>) -> Inputs {
        let mut named: Vec<(&'static str, PathBuf)> = Vec::new();
        if let Some(path) = &volume.volume {
            let dicom_folder = if path.is_dir() {
                Some(path.clone())
            } else if sampar_core::io::dicom::is_dicom_file(path) {
                Some(path.parent().unwrap_or(Path::new(".")).to_path_buf())
            } else {
                None
            };
            named.push(("the input volume", path.clone()));
            if let Some(dir) = dicom_folder {
                if let Ok(entries) = std::fs::read_dir(&dir) {
                    named.extend(
                        entries
                            .filter_map(|e| e.ok())
                            .map(|e| ("a file of the DICOM folder read", e.path())),
                    );
                }
            }
            if let Some(data) = sampar_core::io::nrrd::data_file_of(path) {
                named.push(("the data file of the NRRD header read", data));
            }
        }
        if let Some(tf) = tf.map(Path::new).filter(|p| p.is_file()) {
            named.push(("the transfer function file read", tf.to_path_buf()));
        }
        let files = named
            .into_iter()
            .filter_map(|(what, p)| file_identity(&p).map(|id| (what, p, id)))
            .collect();
        Inputs { files }
    }

    /// Refuses an output (`flag` `given`, resolved to `target`) that is one of the inputs.
    fn check(&self, flag: &str, given: &Path, target: &OutputTarget) -> Result<(), CliError> {
        let OutputTarget::File(path) = target else {
            return Ok(());
        };
        let Some(id) = file_identity(path) else {
            return Ok(()); // a new name cannot be an input
        };
        match self.files.iter().find(|f| f.2 == id) {
            None => Ok(()),
            Some((what, input, _)) => Err(CliError::Core(sampar_core::Error::Output {
                path: given.to_path_buf(),
                reason: format!(
                    "{flag} names {what}, {} (the same file{}); an output never replaces an \
                     input: give it another name",
                    shown(input),
                    if input == given {
                        ""
                    } else {
                        ", by a link or another path"
                    }
                ),
            })),
        }
    }
}

/// The output names of one command, checked as they are added: each resolved (symlinks
/// followed; a directory, FIFO or missing directory refused), none an input, no two alike.
/// Linear in the number of names (an orbit of 100,000 frames checks 100,000 names).
pub(crate) struct OutputNames<'a> {
    inputs: &'a Inputs,
    /// Output identity (canonical directory and file name) to the flag that named it.
    seen: HashMap<PathBuf, String>,
    /// Canonical directories, looked up once each.
    dirs: HashMap<PathBuf, PathBuf>,
    /// The names in each directory that holds an output, listed once when first met.
    listed: HashMap<PathBuf, std::collections::HashSet<std::ffi::OsString>>,
}

impl<'a> OutputNames<'a> {
    pub(crate) fn new(inputs: &'a Inputs) -> OutputNames<'a> {
        OutputNames {
            inputs,
            seen: HashMap::new(),
            dirs: HashMap::new(),
            listed: HashMap::new(),
        }
    }

    /// Checks the output `path` given by `flag`.
    pub(crate) fn add(&mut self, flag: &str, path: &Path) -> Result<(), CliError> {
        // A new name in a directory already checked is a new file there: no look at the disk
        // (an orbit's 100,000 names are checked in a moment).
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if let (Some(names), Some(name)) = (self.listed.get(&dir), path.file_name()) {
            if !names.contains(name) {
                let id = self.identity(path);
                return self.remember(flag, path, id);
            }
        }
        let target = resolve_output(path)?;
        if let (OutputTarget::File(_), Ok(entries)) = (&target, std::fs::read_dir(&dir)) {
            if !self.listed.contains_key(&dir) {
                let names = entries.filter_map(|e| e.ok()).map(|e| e.file_name());
                self.listed.insert(dir.clone(), names.collect());
            }
        }
        self.inputs.check(flag, path, &target)?;
        let OutputTarget::File(file) = &target else {
            return Ok(()); // a device may take several outputs
        };
        let id = self.identity(file);
        self.remember(flag, path, id)
    }

    /// Records output `path` of `flag` as identity `id`, refusing a second output there.
    fn remember(&mut self, flag: &str, path: &Path, id: PathBuf) -> Result<(), CliError> {
        if let Some(other) = self.seen.get(&id) {
            return Err(CliError::Core(sampar_core::Error::Output {
                path: path.to_path_buf(),
                reason: format!(
                    "{other} and {flag} name the same file; give each output its own name"
                ),
            }));
        }
        self.seen.insert(id, flag.to_string());
        Ok(())
    }

    /// The canonical directory of `file` and its name.
    fn identity(&mut self, file: &Path) -> PathBuf {
        let dir = match file.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let canonical = self
            .dirs
            .entry(dir.clone())
            .or_insert_with(|| std::fs::canonicalize(&dir).unwrap_or(dir))
            .clone();
        match file.file_name() {
            Some(name) => canonical.join(name),
            None => canonical,
        }
    }
}

/// Outputs written and not yet in place; dropped uncommitted, they leave nothing behind.
#[derive(Default)]
pub(crate) struct Transaction {
    staged: Vec<Staged>,
}

impl Transaction {
    /// Keeps a written output for [`Transaction::commit`].
    pub(crate) fn add(&mut self, staged: Staged) {
        self.staged.push(staged);
    }

    /// Puts every output in place, in the order written.
    pub(crate) fn commit(self) -> Result<(), CliError> {
        for s in self.staged {
            s.commit()?;
        }
        Ok(())
    }
}
