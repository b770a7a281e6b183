//! The output rule of every command, in one place.
//!
//! - A command writes into a staging folder of its own
//!   (`.photoform-staging-<pid>-<random>`, inside the output folder or beside
//!   an output file) and renames the finished results into place, so a
//!   failed or interrupted input leaves nothing behind.
//! - It never deletes anything it did not create. Every folder photoform
//!   writes holds a manifest, [`MARKER`] (`.photoform`), listing the entries
//!   it wrote there. An earlier result is replaced only when its folder is
//!   recognisably ours (a manifest) and holds nothing else; otherwise the
//!   command refuses (exit 2) and says how to proceed: `--force` (write into
//!   it anyway: files of the user are kept, only files named like our
//!   outputs are replaced) or another `-o`.
//! - An output that is, contains or lies inside an input is refused before
//!   any work, `--force` or not. So is a non-empty `-o` that is the working
//!   folder, one of its parents, or the home folder.
//! - A single output file (`intrinsic compose -o FILE`, `--json FILE`) that
//!   exists is replaced only with `--force`.
//! - SIGINT, SIGTERM and SIGHUP: the staging folders of the input in
//!   progress are removed, folders this run created and left empty too, and
//!   the process exits with 128 + the signal (130, 143, 129); what was
//!   finished stays. A later run removes stale staging folders of ours that
//!   it finds: those holding their owner file unlocked (its run is gone).
//! - One run at a time per output folder: a second run on the same `-o`
//!   while the first is working is refused (an advisory lock on the folder).

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fs::File;
use std::io::ErrorKind;
use std::path::{Component, Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// The manifest photoform writes into every folder it creates or writes into.
pub const MARKER: &str = ".photoform";
/// Prefix of staging folders (followed by `<pid>-<random>`).
const STAGING: &str = ".photoform-staging-";
/// The file inside a staging folder that proves it ours: its creator holds
/// an exclusive lock on it for as long as the folder is in use.
const OWNER: &str = ".photoform-staging-owner";
/// Prefix of a replaced result on its way out (followed by `<pid>-<random>`).
const OLD: &str = ".photoform-old-";
/// Numbers the replaced results of this process.
static OLD_COUNT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
/// The `generator` field of a manifest.
const GENERATOR: &str = "photoform";

/// The `.photoform` manifest (JSON, documented in the README).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Manifest {
    /// Always `"photoform"`.
    generator: String,
    /// The version that last wrote the folder.
    version: String,
    /// The command that last wrote it (`ps`, `render`, ...).
    command: String,
    /// The entries (file and folder names) photoform wrote in this folder.
    entries: BTreeSet<String>,
}

impl Manifest {
    fn new(command: &str) -> Self {
        Manifest {
            generator: GENERATOR.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            command: command.into(),
            entries: BTreeSet::new(),
        }
    }

    /// The manifest of `dir`, if it holds a readable one of ours.
    fn read(dir: &Path) -> Option<Manifest> {
        let text = std::fs::read_to_string(dir.join(MARKER)).ok()?;
        let m: Manifest = serde_json::from_str(&text).ok()?;
        // Every entry must be a plain name inside the folder: a manifest
        // naming `..`, a path or an absolute file was not written by us
        // (or was altered), and the folder is then not recognised as ours.
        let plain = |e: &String| {
            !e.is_empty()
                && e != "."
                && e != ".."
                && !e.contains('/')
                && (!cfg!(windows) || !e.contains('\\'))
                && !e.contains('\0')
                && e != MARKER
        };
        (m.generator == GENERATOR && m.entries.iter().all(plain)).then_some(m)
    }

    /// Writes the manifest into `dir` (temporary file, renamed).
    fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MARKER);
        let tmp = dir.join(format!("{MARKER}.{}.tmp", std::process::id()));
        let text = serde_json::to_string_pretty(self)? + "\n";
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, &path))
            .map_err(|e| {
                let _ = std::fs::remove_file(&tmp);
                anyhow!(OutputError(format!(
                    "cannot write {}: {}",
                    path.display(),
                    io_text(&e)
                )))
            })
    }
}

/// An error writing the outputs: fatal for a batch (exit 2), since the
/// next input would fail the same way.
#[derive(Debug)]
pub struct OutputError(pub String);

impl std::fmt::Display for OutputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for OutputError {}

/// True if `e` is an error writing into `dir` (or an [`OutputError`]).
pub fn is_output_error(e: &anyhow::Error, dir: &Path) -> bool {
    e.chain().any(|c| {
        c.is::<OutputError>()
            || matches!(c.downcast_ref::<photoform::Error>(),
                Some(photoform::Error::Io { path, .. }) if path.starts_with(dir))
    })
}

pub use photoform::error::io_text;

// ---------------------------------------------------------------------------
// Interrupts

/// What an interrupt must remove: staging folders in use, and folders this
/// run created that hold nothing of ours yet (deepest last).
struct Registry {
    staging: Vec<PathBuf>,
    created: Vec<PathBuf>,
}

static REGISTRY: Mutex<Registry> = Mutex::new(Registry {
    staging: Vec::new(),
    created: Vec::new(),
});

fn registry() -> MutexGuard<'static, Registry> {
    REGISTRY.lock().unwrap_or_else(|p| p.into_inner())
}

/// Installs the SIGINT / SIGTERM / SIGHUP handler: a thread that waits for
/// the signal, takes the registry lock (so a rename into place in progress
/// completes first), removes what is registered and exits with 128 + signal.
///
/// # Errors
/// If the handler cannot be installed.
#[cfg(unix)]
pub fn handle_interrupts() -> Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])
        .context("cannot install the interrupt handler")?;
    std::thread::Builder::new()
        .name("photoform-signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                let reg = registry();
                for dir in reg.staging.iter().rev() {
                    remove_staging(dir);
                }
                for dir in reg.created.iter().rev() {
                    let _ = std::fs::remove_dir(dir);
                }
                let name = match sig {
                    SIGINT => "SIGINT",
                    SIGTERM => "SIGTERM",
                    _ => "SIGHUP",
                };
                eprintln!(
                    "photoform: interrupted ({name}): finished outputs kept, the one in progress removed"
                );
                std::process::exit(128 + sig);
            }
        })
        .context("cannot start the interrupt handler")?;
    Ok(())
}

/// No signals to handle here.
#[cfg(not(unix))]
pub fn handle_interrupts() -> Result<()> {
    Ok(())
}

/// Removes a staging folder, retrying while worker threads still create
/// files in it.
fn remove_staging(dir: &Path) {
    for _ in 0..50 {
        match std::fs::remove_dir_all(dir) {
            Err(e) if e.kind() != ErrorKind::NotFound => {
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
            _ => return,
        }
    }
}

/// A staging folder: removed when dropped unless committed. It holds
/// [`OWNER`], locked while the folder is in use, so a later run removes it
/// only once its creator is gone (whatever host or PID namespace that was).
pub struct Stage {
    dir: Option<tempfile::TempDir>,
    _owner: Option<File>,
}

impl Stage {
    fn new(parent: &Path) -> Result<Stage> {
        let failed = |e: std::io::Error| {
            anyhow!(OutputError(format!(
                "cannot create a staging folder in {}: {}",
                parent.display(),
                io_text(&e)
            )))
        };
        let dir = tempfile::Builder::new()
            .prefix(&format!("{STAGING}{}-", std::process::id()))
            .tempdir_in(parent)
            .map_err(failed)?;
        // Locked under another name first, then renamed: an owner file is
        // never seen unlocked while its run lives.
        let fresh = dir.path().join(format!("{OWNER}-new"));
        let owner = File::create(&fresh)
            .and_then(|f| f.lock().map(|()| f))
            .and_then(|f| std::fs::rename(&fresh, dir.path().join(OWNER)).map(|()| f))
            .map_err(failed)?;
        registry().staging.push(dir.path().to_path_buf());
        Ok(Stage {
            dir: Some(dir),
            _owner: Some(owner),
        })
    }

    /// Closes the owner file (its lock goes): just before the folder is
    /// removed or its owner file deleted, so no open file is left inside
    /// it (some file systems cannot remove or rename a folder holding one).
    fn release(&mut self) {
        self._owner = None;
    }

    /// The folder to write into.
    pub fn path(&self) -> &Path {
        self.dir.as_ref().map(|d| d.path()).unwrap_or(Path::new(""))
    }

    /// Forgets the folder (after it was renamed into place); the caller holds the registry lock.
    fn disarm(mut self, reg: &mut Registry) {
        if let Some(d) = self.dir.take() {
            let p = d.keep();
            reg.staging.retain(|s| *s != p);
        }
    }
}

impl Drop for Stage {
    fn drop(&mut self) {
        self.release();
        if let Some(d) = self.dir.take() {
            let p = d.path().to_path_buf();
            let mut reg = registry();
            remove_staging(&p);
            let _ = d.keep();
            reg.staging.retain(|s| *s != p);
        }
    }
}

// ---------------------------------------------------------------------------
// Paths

/// The absolute, symlink-resolved form of `p`, which need not exist: its
/// existing part canonicalised, the rest appended (`.` and `..` applied).
///
/// # Errors
/// A path that cannot be resolved (a symbolic-link loop, no permission).
pub fn resolve(p: &Path) -> Result<PathBuf> {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .context("cannot read the working folder")?
            .join(p)
    };
    let mut cur = PathBuf::new();
    let mut exists = true;
    for comp in abs.components() {
        match comp {
            Component::Prefix(_) | Component::RootDir => cur.push(comp.as_os_str()),
            Component::CurDir => {}
            Component::ParentDir => {
                cur.pop();
            }
            Component::Normal(name) => {
                cur.push(name);
                if exists {
                    match cur.canonicalize() {
                        Ok(c) => cur = c,
                        Err(e) if e.kind() == ErrorKind::NotFound => exists = false,
                        Err(e) => {
                            bail!("{}: {}", p.display(), io_text(&e));
                        }
                    }
                }
            }
        }
    }
    Ok(cur)
}

/// Refuses an output `out` that is, contains or lies inside one of `inputs`.
fn refuse_overlap(out: &Path, resolved: &Path, inputs: &[&Path]) -> Result<()> {
    for input in inputs {
        let r = resolve(input)?;
        let (o, i) = (out.display(), input.display());
        if r == resolved {
            bail!("-o {o} is the input {i}: choose another output");
        }
        if r.starts_with(resolved) {
            bail!("-o {o} contains the input {i}: choose an output outside the inputs");
        }
        if resolved.starts_with(&r) {
            bail!("-o {o} lies inside the input {i}: choose an output outside the inputs");
        }
    }
    Ok(())
}

/// Refuses a non-empty `-o` that is the working folder, one of its parents,
/// or the home folder.
fn refuse_working_folder(out: &Path, resolved: &Path) -> Result<()> {
    let cwd = std::env::current_dir()
        .ok()
        .and_then(|c| c.canonicalize().ok());
    let home = std::env::var_os("HOME").and_then(|h| PathBuf::from(h).canonicalize().ok());
    let what = if cwd.as_deref() == Some(resolved) {
        "the working folder"
    } else if cwd.as_ref().is_some_and(|c| c.starts_with(resolved)) {
        "a parent of the working folder"
    } else if home.as_deref() == Some(resolved) {
        "the home folder"
    } else {
        return Ok(());
    };
    let n = entries(resolved)?.len();
    if n > 0 {
        bail!(
            "-o {}: {what} holds {n} entr{}; photoform writes only into a new, empty or earlier photoform folder: \
             name one, e.g. -o results",
            out.display(),
            if n == 1 { "y" } else { "ies" }
        );
    }
    Ok(())
}

/// The names in `dir`, without our manifest and staging folders.
fn entries(dir: &Path) -> Result<Vec<String>> {
    let mut out = Vec::new();
    let rd = std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for e in rd {
        let e = e.with_context(|| format!("cannot list {}", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name == MARKER
            || name.starts_with(&format!("{MARKER}."))
            || name.starts_with(STAGING)
            || name.starts_with(OLD)
        {
            continue;
        }
        out.push(name);
    }
    out.sort();
    Ok(out)
}

/// The entries of `dir` that photoform did not write (recursively, as
/// `sub/name`): empty when the folder is ours and holds nothing else.
fn foreign(dir: &Path) -> Result<Vec<String>> {
    let names = entries(dir)?;
    let Some(m) = Manifest::read(dir) else {
        return Ok(names);
    };
    let mut out = Vec::new();
    for n in names {
        let p = dir.join(&n);
        let meta = p
            .symlink_metadata()
            .with_context(|| format!("cannot inspect {}", p.display()))?;
        if !m.entries.contains(&n) || meta.file_type().is_symlink() {
            out.push(n);
        } else if meta.is_dir() {
            out.extend(foreign(&p)?.into_iter().map(|s| format!("{n}/{s}")));
        }
    }
    Ok(out)
}

/// True if `dir` is a folder of ours holding nothing else (a manifest, no
/// foreign entry).
fn ours(dir: &Path) -> Result<bool> {
    Ok(Manifest::read(dir).is_some() && foreign(dir)?.is_empty())
}

/// Removes what photoform wrote in `dir` (as its manifest lists), then the
/// manifest and the folder if that left it empty. Nothing else is touched.
fn remove_ours(dir: &Path) -> Result<()> {
    if let Some(m) = Manifest::read(dir) {
        for n in &m.entries {
            remove_entry(&dir.join(n))?;
        }
    }
    let _ = std::fs::remove_file(dir.join(MARKER));
    let _ = std::fs::remove_dir(dir);
    Ok(())
}

/// Removes one entry photoform wrote: a file, or a folder of ours.
fn remove_entry(p: &Path) -> Result<()> {
    match p.symlink_metadata() {
        Ok(m) if m.is_dir() => remove_ours(p),
        Ok(_) => std::fs::remove_file(p)
            .or_else(|e| {
                if e.kind() == ErrorKind::NotFound {
                    Ok(())
                } else {
                    Err(e)
                }
            })
            .with_context(|| format!("cannot remove the earlier output {}", p.display())),
        Err(_) => Ok(()),
    }
}

/// Removes staging and replaced folders of ours in `dir` that their run
/// left behind. A staging folder is removed only if it holds its [`OWNER`]
/// file and nobody holds that file's lock (its run is gone, on whatever
/// host or in whatever PID namespace it ran); a replaced result only if its
/// manifest is ours and its process is gone, and then only what the
/// manifest lists. A folder of the user's that merely has such a name is
/// never touched.
fn remove_stale(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        if !e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(STAGING) {
            // Only a regular file (opening a pipe would wait forever).
            let path = e.path().join(OWNER);
            if !path.symlink_metadata().is_ok_and(|m| m.is_file()) {
                continue;
            }
            let Ok(owner) = File::open(&path) else {
                continue;
            };
            if owner.try_lock().is_ok() {
                let _ = std::fs::remove_dir_all(e.path());
            }
        } else if let Some(rest) = name.strip_prefix(OLD) {
            let pid: Option<u32> = rest.split('-').next().and_then(|p| p.parse().ok());
            if pid.is_some_and(|p| p != std::process::id() && !alive(p))
                && Manifest::read(&e.path()).is_some()
            {
                let _ = remove_ours(&e.path());
            }
        }
    }
}

/// Whether process `pid` exists (Linux: `/proc`; elsewhere assumed alive).
fn alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Creates `dir` and its missing parents; returns those created (outermost first).
fn create_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut missing = Vec::new();
    let mut p = dir.to_path_buf();
    while !p.as_os_str().is_empty() && p.symlink_metadata().is_err() {
        missing.push(p.clone());
        if !p.pop() {
            break;
        }
    }
    missing.reverse();
    for d in &missing {
        match std::fs::create_dir(d) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::AlreadyExists => {}
            Err(e) => {
                for c in missing.iter().rev() {
                    let _ = std::fs::remove_dir(c);
                }
                bail!(OutputError(format!(
                    "cannot create {}: {}",
                    d.display(),
                    io_text(&e)
                )));
            }
        }
    }
    Ok(missing)
}

/// Renames `from` to `to`, as an output error naming `to`.
fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to).map_err(|e| {
        anyhow!(OutputError(format!(
            "cannot move the outputs to {}: {}",
            to.display(),
            io_text(&e)
        )))
    })
}

/// The refusal for a folder with entries photoform did not write.
fn refusal(dir: &Path, foreign: &[String]) -> anyhow::Error {
    let shown: Vec<&str> = foreign.iter().take(3).map(String::as_str).collect();
    let more = if foreign.len() > 3 {
        format!(" and {} more", foreign.len() - 3)
    } else {
        String::new()
    };
    anyhow!(
        "{} holds {} entr{} photoform did not write ({}{more}); it is never deleted or overwritten: \
         choose another -o, or pass --force to write into it (your files are kept, only those named \
         like our outputs are replaced)",
        dir.display(),
        foreign.len(),
        if foreign.len() == 1 { "y" } else { "ies" },
        shown.join(", ")
    )
}

// ---------------------------------------------------------------------------
// Output folders

/// What a command writes into its `-o` folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The folder is the result (render, integrate): it must be new, empty
    /// or an earlier result of ours holding nothing else; a new result
    /// replaces it.
    Result,
    /// The folder collects results (ps, demo: a folder per input; colour,
    /// constancy, intrinsic: files per input): other entries are left alone,
    /// ours are replaced, a name of somebody else's is refused.
    Collection,
}

/// A claimed `-o` folder: checked, created if missing, locked for this run.
pub struct OutDir {
    path: PathBuf,
    kind: Kind,
    force: bool,
    manifest: Manifest,
    created: Vec<PathBuf>,
    committed: bool,
    _lock: File,
}

impl OutDir {
    /// Claims `path` for `command`: every check happens here, before any work.
    ///
    /// # Errors
    /// An output that overlaps an input, a non-empty working folder, a file
    /// where a folder is expected, a [`Kind::Result`] folder with entries
    /// photoform did not write (unless `force`), a folder in use by another
    /// run, or one that cannot be created.
    pub fn claim(
        path: &Path,
        inputs: &[&Path],
        command: &str,
        kind: Kind,
        force: bool,
    ) -> Result<OutDir> {
        OutDir::claim_inner(path, inputs, command, kind, force, false)
    }

    /// [`claim`](OutDir::claim) of a [`Kind::Collection`] folder that waits
    /// while another run holds it (the tasks of a distributed batch commit
    /// one after another; each holds the folder only to check and commit).
    ///
    /// # Errors
    /// As [`claim`](OutDir::claim), but for the folder being in use.
    pub fn collection_waiting(
        path: &Path,
        inputs: &[&Path],
        command: &str,
        force: bool,
    ) -> Result<OutDir> {
        OutDir::claim_inner(path, inputs, command, Kind::Collection, force, true)
    }

    fn claim_inner(
        path: &Path,
        inputs: &[&Path],
        command: &str,
        kind: Kind,
        force: bool,
        wait: bool,
    ) -> Result<OutDir> {
        let resolved = resolve(path)?;
        refuse_overlap(path, &resolved, inputs)?;
        let created = match path.symlink_metadata() {
            Ok(_) if !path.is_dir() => {
                bail!(
                    "-o {}: exists and is not a folder; choose a folder name",
                    path.display()
                )
            }
            Ok(_) => {
                refuse_working_folder(path, &resolved)?;
                if kind == Kind::Result && !force {
                    let f = foreign(path)?;
                    if !f.is_empty() {
                        return Err(refusal(path, &f));
                    }
                }
                Vec::new()
            }
            Err(_) => create_dirs(path)?,
        };
        let lock = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let locked = if wait {
            lock.lock().map_err(std::fs::TryLockError::Error)
        } else {
            lock.try_lock()
        };
        if let Err(e) = locked {
            for d in created.iter().rev() {
                let _ = std::fs::remove_dir(d);
            }
            return Err(match e {
                std::fs::TryLockError::WouldBlock => anyhow!(
                    "{} is in use by another photoform run: wait for it to finish or choose another -o",
                    path.display()
                ),
                std::fs::TryLockError::Error(e) => {
                    anyhow!("cannot lock {}: {}", path.display(), io_text(&e))
                }
            });
        }
        remove_stale(path);
        registry().created.extend(created.iter().cloned());
        let mut manifest = Manifest::read(path).unwrap_or_else(|| Manifest::new(command));
        command.clone_into(&mut manifest.command);
        env!("CARGO_PKG_VERSION").clone_into(&mut manifest.version);
        Ok(OutDir {
            path: path.to_path_buf(),
            kind,
            force,
            manifest,
            created,
            committed: false,
            _lock: lock,
        })
    }

    /// [`claim`](OutDir::claim) of a [`Kind::Collection`] folder.
    ///
    /// # Errors
    /// As [`claim`](OutDir::claim).
    pub fn collection(path: &Path, inputs: &[&Path], command: &str, force: bool) -> Result<OutDir> {
        OutDir::claim(path, inputs, command, Kind::Collection, force)
    }

    /// The folder, as the user named it.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Checks, before any work, that the result folder `name` may be
    /// written: new, or ours and holding nothing else (or `--force`).
    ///
    /// # Errors
    /// The refusal, naming the folder and what is in it.
    pub fn check_folder(&self, name: &str) -> Result<()> {
        let target = self.path.join(name);
        match target.symlink_metadata() {
            Err(_) => Ok(()),
            Ok(m) if !m.is_dir() => bail!(
                "{} exists and is not a folder photoform wrote; choose another -o",
                target.display()
            ),
            Ok(_) if unreadable_manifest(&target) => Err(not_a_manifest(&target)),
            Ok(_) if self.force => Ok(()),
            Ok(_) => {
                let f = foreign(&target)?;
                if f.is_empty() {
                    Ok(())
                } else {
                    Err(refusal(&target, &f))
                }
            }
        }
    }

    /// Checks, before any work, that the file `name` may be written into
    /// the output folder: new, ours, or `--force` (the rule of
    /// [`OutDir::commit_files`]).
    ///
    /// # Errors
    /// The refusal, naming the file.
    pub fn check_file(&self, name: &str) -> Result<()> {
        let t = self.path.join(name);
        if t.symlink_metadata().is_ok_and(|m| m.is_dir()) && !ours(&t)? {
            // Never removed, --force or not (it may hold the user's files).
            bail!(
                "{} is a folder photoform did not write, where this output goes; it is never replaced: \
                 move it, or choose another -o",
                t.display()
            );
        }
        if t.symlink_metadata().is_ok() && !self.manifest.entries.contains(name) && !self.force {
            bail!(
                "{} exists and photoform did not write it; it is never overwritten: choose another -o, \
                 or pass --force to replace it",
                t.display()
            );
        }
        Ok(())
    }

    /// A new staging folder inside the output folder.
    ///
    /// # Errors
    /// An [`OutputError`] if it cannot be created.
    pub fn stage(&self) -> Result<Stage> {
        Stage::new(&self.path)
    }

    /// Renames the staged folder into place as `name`, replacing an earlier
    /// result of ours (keeping its permissions), merging into an empty
    /// folder of the user's, and with `--force` into somebody else's folder.
    ///
    /// # Errors
    /// A refusal or an [`OutputError`]; nothing of the earlier result is
    /// lost on error.
    pub fn commit_folder(&mut self, mut stage: Stage, name: &str) -> Result<PathBuf> {
        mark_tree(stage.path(), &self.manifest.command)?;
        // The staging folder becomes the result: without its owner file (a
        // folder without one is never taken for a stale staging folder).
        let owner = stage.path().join(OWNER);
        std::fs::remove_file(&owner).map_err(|e| {
            anyhow!(OutputError(format!(
                "cannot remove {}: {}",
                owner.display(),
                io_text(&e)
            )))
        })?;
        stage.release();
        let target = self.path.join(name);
        let mut reg = registry();
        match target.symlink_metadata() {
            Err(_) => rename(stage.path(), &target)?,
            Ok(m) if !m.is_dir() => bail!(
                "{} exists and is not a folder photoform wrote",
                target.display()
            ),
            Ok(_) => {
                let f = foreign(&target)?;
                let manifest = Manifest::read(&target);
                if unreadable_manifest(&target) {
                    return Err(not_a_manifest(&target));
                }
                if f.is_empty() && manifest.is_none() {
                    // An empty folder of the user's: the result goes into
                    // it (the folder itself, its permissions, stay). Should
                    // the merge fail halfway, what it moved goes back.
                    if let Err(e) = merge(stage.path(), &target) {
                        unmerge(stage.path(), &target);
                        return Err(e);
                    }
                    remove_staging(stage.path());
                } else if f.is_empty() {
                    // The new result keeps the folder's permissions.
                    if let Ok(m) = target.metadata() {
                        let _ = std::fs::set_permissions(stage.path(), m.permissions());
                    }
                    let old = self.path.join(format!(
                        "{OLD}{}-{}",
                        std::process::id(),
                        OLD_COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
                    ));
                    std::fs::rename(&target, &old).map_err(|e| {
                        anyhow!(OutputError(format!(
                            "cannot move the earlier {} aside: {}",
                            target.display(),
                            io_text(&e)
                        )))
                    })?;
                    if let Err(e) = rename(stage.path(), &target) {
                        let _ = std::fs::rename(&old, &target);
                        return Err(e);
                    }
                    remove_ours(&old)?;
                } else if self.force {
                    merge(stage.path(), &target)?;
                    remove_staging(stage.path());
                } else {
                    return Err(refusal(&target, &f));
                }
            }
        }
        stage.disarm(&mut reg);
        self.manifest.entries.insert(name.to_string());
        self.note_commit(&mut reg)?;
        Ok(target)
    }

    /// Moves the staged files into the output folder. With `replace`
    /// (a [`Kind::Result`] folder) the earlier result's other files go;
    /// otherwise they stay.
    ///
    /// # Errors
    /// A name that exists and is not ours (unless `--force`), or an
    /// [`OutputError`]; checked before anything is moved.
    pub fn commit_files(&mut self, mut stage: Stage) -> Result<Vec<PathBuf>> {
        let new = entries(stage.path())?;
        for n in &new {
            self.check_file(n)?;
            let (from, to) = (stage.path().join(n), self.path.join(n));
            if from.is_dir() && to.symlink_metadata().is_ok_and(|m| !m.is_dir()) {
                bail!(
                    "{} is a file where this result has a folder; it is never replaced: move it, or choose \
                     another -o",
                    to.display()
                );
            }
        }
        mark_subfolders(stage.path(), &self.manifest.command)?;
        let mut reg = registry();
        let mut moved = Vec::new();
        for n in &new {
            let (from, to) = (stage.path().join(n), self.path.join(n));
            if to.symlink_metadata().is_ok_and(|m| m.is_dir()) {
                remove_entry(&to)?;
            }
            rename(&from, &to)?;
            self.manifest.entries.insert(n.clone());
            moved.push(to);
        }
        if self.kind == Kind::Result {
            let stale: Vec<String> = self
                .manifest
                .entries
                .iter()
                .filter(|e| !new.contains(e))
                .cloned()
                .collect();
            for e in stale {
                remove_entry(&self.path.join(&e))?;
                self.manifest.entries.remove(&e);
            }
        }
        stage.release();
        remove_staging(stage.path());
        stage.disarm(&mut reg);
        self.note_commit(&mut reg)?;
        Ok(moved)
    }

    /// Writes the manifest; the folders this run created now hold results.
    fn note_commit(&mut self, reg: &mut Registry) -> Result<()> {
        self.manifest.write(&self.path)?;
        if !self.committed {
            self.committed = true;
            reg.created.retain(|c| !self.created.contains(c));
        }
        Ok(())
    }
}

/// Removes the (empty) folders a run created when it wrote nothing.
fn remove_created(created: &[PathBuf], wrote: bool) {
    if !wrote {
        let mut reg = registry();
        for d in created.iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
        reg.created.retain(|c| !created.contains(c));
    }
}

impl Drop for OutDir {
    /// A run that wrote nothing leaves no folder behind that it created.
    fn drop(&mut self) {
        remove_created(&self.created, self.committed);
    }
}

/// Writes the manifest of `dir` (its current entries) and of every subfolder.
fn mark_tree(dir: &Path, command: &str) -> Result<()> {
    mark_subfolders(dir, command)?;
    let mut m = Manifest::new(command);
    m.entries = entries(dir)?.into_iter().collect();
    m.write(dir)
}

/// Writes the manifest of every subfolder of `dir`.
fn mark_subfolders(dir: &Path, command: &str) -> Result<()> {
    for n in entries(dir)? {
        let p = dir.join(&n);
        if p.symlink_metadata().is_ok_and(|m| m.is_dir()) {
            mark_tree(&p, command)?;
        }
    }
    Ok(())
}

/// Whether `dir` holds a `.photoform` that is no manifest photoform can
/// read (the user's, or altered): the folder is then not known to be ours.
fn unreadable_manifest(dir: &Path) -> bool {
    dir.join(MARKER).symlink_metadata().is_ok() && Manifest::read(dir).is_none()
}

/// The refusal for [`unreadable_manifest`].
fn not_a_manifest(dir: &Path) -> anyhow::Error {
    anyhow!(
        "{} is not a manifest photoform can read, so {} is not known to be ours: move it, or choose another -o",
        dir.join(MARKER).display(),
        dir.display()
    )
}

/// Undoes a [`merge`] into a folder that was empty: moves the staged
/// entries that reached `target` back into `stage` (which is then removed),
/// and `target`'s manifest if the merge wrote one.
fn unmerge(stage: &Path, target: &Path) {
    let new = Manifest::read(stage).unwrap_or_else(|| Manifest::new(""));
    for n in &new.entries {
        let (from, to) = (stage.join(n), target.join(n));
        if from.symlink_metadata().is_err() && to.symlink_metadata().is_ok() {
            let _ = std::fs::rename(&to, &from);
        }
    }
    if Manifest::read(target).is_some() {
        let _ = std::fs::remove_file(target.join(MARKER));
    }
}

/// Moves the staged entries into `target`: `--force` into somebody else's
/// folder, or into an empty folder of the user's. It moves them over,
/// replaces our earlier files that the new result does not have, keeps
/// everything else, and records what is ours.
fn merge(stage: &Path, target: &Path) -> Result<()> {
    if let Some(c) = merge_conflict(stage, target)? {
        bail!(
            "{} stands where this result has {} of that name; nothing was merged: move it, or choose another -o",
            c.display(),
            if c.is_dir() {
                "a file (it is a folder holding files photoform did not write)"
            } else {
                "a folder (it is a file)"
            }
        );
    }
    merge_checked(stage, target)
}

/// The first place where [`merge`] would have to put a staged file over a
/// folder that is not ours, or a staged folder over a file (it replaces
/// neither).
fn merge_conflict(stage: &Path, target: &Path) -> Result<Option<PathBuf>> {
    let new = Manifest::read(stage).unwrap_or_else(|| Manifest::new(""));
    for n in &new.entries {
        let (from, to) = (stage.join(n), target.join(n));
        let from_dir = from.symlink_metadata().is_ok_and(|m| m.is_dir());
        match to.symlink_metadata() {
            // A file (or link) of anybody's where this result has a folder.
            Ok(m) if !m.is_dir() && from_dir => return Ok(Some(to)),
            Ok(m) if m.is_dir() && !ours(&to)? => {}
            _ => continue,
        }
        if !from_dir {
            return Ok(Some(to));
        }
        if let Some(c) = merge_conflict(&from, &to)? {
            return Ok(Some(c));
        }
    }
    Ok(None)
}

/// [`merge`] once [`merge_conflict`] found nothing in the way.
fn merge_checked(stage: &Path, target: &Path) -> Result<()> {
    let new = Manifest::read(stage).unwrap_or_else(|| Manifest::new(""));
    let old = Manifest::read(target);
    if let Some(old) = &old {
        for e in old.entries.iter().filter(|e| !new.entries.contains(*e)) {
            remove_entry(&target.join(e))?;
        }
    }
    for n in &new.entries {
        let to = target.join(n);
        if to.symlink_metadata().is_ok_and(|m| m.is_dir()) {
            if ours(&to)? {
                remove_entry(&to)?;
            } else {
                merge_checked(&stage.join(n), &to)?;
                continue;
            }
        }
        rename(&stage.join(n), &to)?;
    }
    new.write(target)
}

// ---------------------------------------------------------------------------
// Single output files

/// A claimed output file (`intrinsic compose -o FILE`, `--json FILE`).
pub struct OutFile {
    path: PathBuf,
    parent: PathBuf,
    created: Vec<PathBuf>,
    written: bool,
}

impl OutFile {
    /// Claims `path`: not an input, not a folder, and replaced only with `force`.
    ///
    /// # Errors
    /// The refusal, or a parent folder that cannot be created.
    pub fn claim(path: &Path, inputs: &[&Path], force: bool) -> Result<OutFile> {
        let resolved = resolve(path)?;
        for input in inputs {
            let r = resolve(input)?;
            if r == resolved {
                bail!(
                    "{} is also an input: choose another output file",
                    path.display()
                );
            }
            if resolved.starts_with(&r) {
                bail!(
                    "{} lies inside the input {}: choose an output outside the inputs",
                    path.display(),
                    input.display()
                );
            }
        }
        if path.is_dir() {
            bail!("{}: is a folder; name a file", path.display());
        }
        if let Ok(m) = path.symlink_metadata() {
            if !m.file_type().is_file() {
                bail!(
                    "{} exists and is not a regular file (a symbolic link, device, pipe or socket); \
                     photoform replaces only regular files: choose another name",
                    path.display()
                );
            }
            if !force {
                bail!(
                    "{} exists; photoform replaces a file only when asked: pass --force, or choose another name",
                    path.display()
                );
            }
        }
        let parent = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let created = create_dirs(&parent)?;
        registry().created.extend(created.iter().cloned());
        remove_stale(&parent);
        Ok(OutFile {
            path: path.to_path_buf(),
            parent,
            created,
            written: false,
        })
    }

    /// Writes the file through a staging folder beside it: `write` gets the
    /// staged path, which is renamed into place when it succeeds.
    ///
    /// # Errors
    /// Whatever `write` returns, or an [`OutputError`].
    pub fn write(&mut self, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        self.prepare(write)?.commit()
    }

    /// The first half of [`OutFile::write`]: writes the staged file and
    /// keeps it staged until [`Prepared::commit`] (dropped uncommitted, it
    /// is removed). Several outputs of one run are all written before any
    /// is put in place, so a full disk leaves none of them half-done.
    ///
    /// # Errors
    /// Whatever `write` returns, or an [`OutputError`].
    pub fn prepare(&mut self, write: impl FnOnce(&Path) -> Result<()>) -> Result<Prepared<'_>> {
        let stage = Stage::new(&self.parent)?;
        let name = self.path.file_name().unwrap_or(std::ffi::OsStr::new("out"));
        let staged = stage.path().join(name);
        // An I/O error of the staged file is told of the file asked for.
        write(&staged).map_err(|e| match e.downcast::<photoform::Error>() {
            Ok(photoform::Error::Io { path, source }) if path == staged => {
                photoform::Error::io(&self.path, source).into()
            }
            Ok(photoform::Error::Format { path, message }) if path == staged => {
                photoform::Error::format(&self.path, message).into()
            }
            Ok(other) => other.into(),
            Err(e) => e,
        })?;
        Ok(Prepared {
            out: self,
            stage,
            staged,
        })
    }
}

/// A written, not yet committed output file ([`OutFile::prepare`]).
#[must_use = "a prepared file is removed unless committed"]
pub struct Prepared<'a> {
    out: &'a mut OutFile,
    stage: Stage,
    staged: PathBuf,
}

impl Prepared<'_> {
    /// Renames the staged file into place.
    ///
    /// # Errors
    /// An [`OutputError`].
    pub fn commit(self) -> Result<()> {
        Prepared::commit_all(vec![self])
    }

    /// Renames the staged files into place, one after another under one
    /// hold of the registry (an interrupt waits until all are in place).
    ///
    /// # Errors
    /// An [`OutputError`] (the files before it are in place; it and those
    /// after it are removed).
    pub fn commit_all(files: Vec<Prepared<'_>>) -> Result<()> {
        let mut result = Ok(());
        let mut left = Vec::new();
        {
            let mut reg = registry();
            let mut it = files.into_iter();
            for f in it.by_ref() {
                if let Err(e) = rename(&f.staged, &f.out.path) {
                    result = Err(e);
                    left.push(f);
                    break;
                }
                f.placed(&mut reg);
            }
            left.extend(it);
        }
        // Dropped without the registry held: each removes its staging
        // folder, which takes the registry itself.
        drop(left);
        result
    }

    /// The bookkeeping once the file is in place; the caller holds the registry.
    fn placed(self, reg: &mut Registry) {
        let Prepared { out, mut stage, .. } = self;
        stage.release();
        remove_staging(stage.path());
        stage.disarm(reg);
        if !out.written {
            out.written = true;
            reg.created.retain(|c| !out.created.contains(c));
        }
    }
}

impl OutFile {
    /// Writes `value` as pretty JSON with a final newline (through [`OutFile::write`]).
    ///
    /// # Errors
    /// As [`OutFile::write`].
    pub fn write_json(&mut self, value: &impl serde::Serialize) -> Result<()> {
        self.prepare_json(value)?.commit()
    }

    /// [`OutFile::prepare`] of `value` as [`OutFile::write_json`] writes it.
    ///
    /// # Errors
    /// As [`OutFile::prepare`].
    pub fn prepare_json(&mut self, value: &impl serde::Serialize) -> Result<Prepared<'_>> {
        let text = serde_json::to_string_pretty(value)? + "\n";
        self.prepare(|tmp| {
            std::fs::write(tmp, &text).map_err(|e| photoform::Error::io(tmp, e).into())
        })
    }
}

impl Drop for OutFile {
    fn drop(&mut self) {
        remove_created(&self.created, self.written);
    }
}

/// Whether photoform uses `name` itself in an output folder (its
/// manifest, staging and replaced folders, the gallery).
pub fn reserved(name: &str) -> bool {
    name.starts_with(MARKER) || name == "index.html"
}

/// Unique output names for `inputs`: `name(input)`, with `-2`, `-3` ... for
/// repeats, so two inputs never write the same outputs.
pub fn unique_names(inputs: &[PathBuf], name: impl Fn(&Path) -> String) -> Vec<String> {
    let mut seen = std::collections::HashMap::<String, usize>::new();
    let mut taken = std::collections::HashSet::<String>::new();
    inputs
        .iter()
        .map(|p| {
            let mut base = name(p);
            // Names photoform uses itself (its manifest, staging and
            // replaced folders, the gallery) are never given to an input's
            // outputs.
            if reserved(&base) {
                base.insert(0, '_');
            }
            let k = seen.entry(base.clone()).or_insert(0);
            loop {
                *k += 1;
                let cand = if *k == 1 {
                    base.clone()
                } else {
                    format!("{base}-{k}")
                };
                if taken.insert(cand.clone()) {
                    return cand;
                }
            }
        })
        .collect()
}

/// Refuses two outputs of one command at the same place, or one inside
/// the other (`what` names each, e.g. `-o`, `--report`).
///
/// # Errors
/// The refusal, naming both.
pub fn refuse_same(outputs: &[(&str, &Path)]) -> Result<()> {
    let resolved: Vec<PathBuf> = outputs
        .iter()
        .map(|(_, p)| resolve(p))
        .collect::<Result<_>>()?;
    for i in 0..outputs.len() {
        for j in i + 1..outputs.len() {
            let (a, b) = (&resolved[i], &resolved[j]);
            if a == b || a.starts_with(b) || b.starts_with(a) {
                bail!(
                    "{} {} and {} {} are the same place (or one lies inside the other): give each output its own path",
                    outputs[i].0,
                    outputs[i].1.display(),
                    outputs[j].0,
                    outputs[j].1.display()
                );
            }
        }
    }
    Ok(())
}

/// The paths of `v` as the inputs of a claim.
pub fn paths(v: &[PathBuf]) -> Vec<&Path> {
    v.iter().map(PathBuf::as_path).collect()
}

/// The file stem of `p` as an output name (`image` if it has none).
pub fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "image".into())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn an_unmerge_moves_back_what_a_merge_moved() {
        let tmp = tempfile::tempdir().unwrap();
        let (stage, target) = (tmp.path().join("stage"), tmp.path().join("target"));
        std::fs::create_dir_all(stage.join("sub")).unwrap();
        std::fs::create_dir(&target).unwrap();
        std::fs::write(stage.join("a.png"), b"a").unwrap();
        std::fs::write(stage.join("sub/b.png"), b"b").unwrap();
        let mut m = Manifest::new("ps");
        m.entries.extend(["a.png".to_string(), "sub".to_string()]);
        m.write(&stage).unwrap();
        // Halfway: `a.png` moved and the target's manifest written.
        std::fs::rename(stage.join("a.png"), target.join("a.png")).unwrap();
        m.write(&target).unwrap();
        unmerge(&stage, &target);
        assert_eq!(std::fs::read_dir(&target).unwrap().count(), 0);
        assert_eq!(std::fs::read(stage.join("a.png")).unwrap(), b"a");
        assert_eq!(std::fs::read(stage.join("sub/b.png")).unwrap(), b"b");
    }

    #[test]
    fn prepared_files_are_put_in_place_together_or_not_at_all() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a.bin"), tmp.path().join("b.json"));
        let mut fa = OutFile::claim(&a, &[], false).unwrap();
        let mut fb = OutFile::claim(&b, &[], false).unwrap();
        let pa = fa
            .prepare(|t| std::fs::write(t, b"model").map_err(|e| photoform::Error::io(t, e).into()))
            .unwrap();
        // The second fails (as a full disk would): its error names the file
        // asked for, not the staged one, and the first is never put in place.
        let e = fb
            .prepare(|t| {
                Err(
                    photoform::Error::io(t, std::io::Error::from(std::io::ErrorKind::StorageFull))
                        .into(),
                )
            })
            .err()
            .unwrap();
        assert!(e.to_string().starts_with(&b.display().to_string()), "{e}");
        drop(pa);
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
        // Both written, then both committed.
        let pa = fa
            .prepare(|t| std::fs::write(t, b"model").map_err(|e| photoform::Error::io(t, e).into()))
            .unwrap();
        let pb = fb.prepare_json(&serde_json::json!({"k": 1})).unwrap();
        assert!(!a.exists() && !b.exists());
        pa.commit().unwrap();
        pb.commit().unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"model");
        assert_eq!(std::fs::read_to_string(&b).unwrap(), "{\n  \"k\": 1\n}\n");
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 2);
    }

    #[test]
    fn unique_names_suffix_repeats_and_avoid_clashes() {
        let p: Vec<PathBuf> = ["a/x.png", "b/x.png", "x-2.png", "c/x.jpg"]
            .iter()
            .map(PathBuf::from)
            .collect();
        assert_eq!(unique_names(&p, stem), ["x", "x-2", "x-2-2", "x-3"]);
    }

    #[test]
    fn resolve_handles_missing_tails_and_dots() {
        let tmp = tempfile::tempdir().unwrap();
        let base = tmp.path().canonicalize().unwrap();
        assert_eq!(
            resolve(&tmp.path().join("new/./deeper/../x")).unwrap(),
            base.join("new/x")
        );
    }

    #[test]
    fn foreign_entries_are_found_recursively() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        std::fs::write(d.join("a.png"), b"x").unwrap();
        std::fs::create_dir(d.join("sub")).unwrap();
        std::fs::write(d.join("sub/b.png"), b"x").unwrap();
        assert_eq!(foreign(d).unwrap(), ["a.png", "sub"]);
        mark_tree(d, "test").unwrap();
        assert!(foreign(d).unwrap().is_empty());
        std::fs::write(d.join("sub/mine.txt"), b"x").unwrap();
        assert_eq!(foreign(d).unwrap(), ["sub/mine.txt"]);
        remove_ours(d).unwrap();
        // Only the user's file and the folders holding it are left.
        assert!(d.join("sub/mine.txt").is_file());
        assert!(!d.join("a.png").exists() && !d.join("sub/b.png").exists());
    }

    #[test]
    fn a_merge_never_puts_a_folder_over_a_file_or_a_file_over_a_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let (stage, target) = (tmp.path().join("stage"), tmp.path().join("target"));
        std::fs::create_dir_all(stage.join("sub")).unwrap();
        std::fs::write(stage.join("sub/x.png"), b"new").unwrap();
        std::fs::write(stage.join("a.png"), b"new").unwrap();
        mark_tree(&stage, "test").unwrap();
        // The user's file where the result has a folder.
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("sub"), b"mine").unwrap();
        let e = merge(&stage, &target).unwrap_err().to_string();
        assert!(
            e.contains("nothing was merged") && e.contains("a folder (it is a file)"),
            "{e}"
        );
        assert_eq!(std::fs::read(target.join("sub")).unwrap(), b"mine");
        assert!(!target.join("a.png").exists(), "nothing moved");
        // The user's folder, even empty, where the result has a file.
        std::fs::remove_file(target.join("sub")).unwrap();
        std::fs::create_dir(target.join("a.png")).unwrap();
        let e = merge(&stage, &target).unwrap_err().to_string();
        assert!(e.contains("a file (it is a folder"), "{e}");
        assert!(target.join("a.png").is_dir() && !target.join("sub").exists());
        // Nothing in the way: merged, the user's folder kept beside.
        std::fs::remove_dir(target.join("a.png")).unwrap();
        std::fs::create_dir(target.join("mine")).unwrap();
        merge(&stage, &target).unwrap();
        assert_eq!(std::fs::read(target.join("sub/x.png")).unwrap(), b"new");
        assert!(target.join("mine").is_dir());
    }
}
