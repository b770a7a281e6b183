//! The output rule, end to end: no command deletes or overwrites what it did
//! not write, outputs never overlap inputs, interrupted runs leave nothing
//! behind, two inputs of the same name never share outputs.

#![allow(clippy::unwrap_used)]

use assert_cmd::Command;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn cli() -> Command {
    Command::cargo_bin("photoform").unwrap()
}

fn bin() -> PathBuf {
    assert_cmd::cargo::cargo_bin("photoform")
}

/// Every file under `dir` (relative path -> bytes), to compare byte for byte.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn render_to(dir: &Path, extra: &[&str]) {
    let mut c = cli();
    c.args(["render", "--size", "40x32", "-o"])
        .arg(dir)
        .args(extra);
    if !extra.contains(&"--lights") {
        c.args(["--lights", "6"]);
    }
    c.assert().success();
}

/// `photoform ps DATASET -o OUT -q`, which must succeed.
fn ps_ok(dataset: &Path, out: &Path) {
    cli()
        .arg("ps")
        .arg(dataset)
        .arg("-o")
        .arg(out)
        .arg("-q")
        .assert()
        .success();
}

/// Runs and returns (exit code, stderr).
fn run(cmd: &mut Command) -> (i32, String) {
    let out = cmd.output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A user's folder: a dataset, a normal map and files of their own.
fn user_folder() -> (tempfile::TempDir, BTreeMap<PathBuf, Vec<u8>>) {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("scan"), &[]);
    std::fs::copy(d.join("scan/normals_gt.png"), d.join("normal_map.png")).unwrap();
    std::fs::write(d.join("notes.txt"), b"my notes, not photoform's").unwrap();
    std::fs::create_dir(d.join("thesis")).unwrap();
    std::fs::write(d.join("thesis/chapter1.tex"), b"\\chapter{One}").unwrap();
    let before = snapshot(d);
    (tmp, before)
}

#[test]
fn integrate_into_the_working_folder_is_refused() {
    let (tmp, before) = user_folder();
    let (code, err) =
        run(cli()
            .current_dir(tmp.path())
            .args(["integrate", "normal_map.png", "-o", "."]));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("-o ."), "{err}");
    assert_eq!(snapshot(tmp.path()), before, "the folder changed");
}

#[test]
fn the_parent_folder_is_refused_unless_empty() {
    let (tmp, before) = user_folder();
    let (code, err) = run(cli()
        .current_dir(tmp.path().join("thesis"))
        .args(["render", "--size", "16", "-o", ".."]));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("-o ..") && err.contains("parent of the working folder"),
        "{err}"
    );
    assert_eq!(snapshot(tmp.path()), before);
    // An empty working folder is fine.
    let empty = tempfile::tempdir().unwrap();
    cli()
        .current_dir(empty.path())
        .args(["render", "--size", "16", "--lights", "3", "-o", "."])
        .assert()
        .success();
    assert!(empty.path().join("lights.txt").is_file());
}

#[test]
fn render_and_integrate_never_wipe_a_users_folder() {
    let (tmp, before) = user_folder();
    let d = tmp.path();
    for args in [
        vec!["render", "--size", "16", "-o"],
        vec!["integrate", "normal_map.png", "-o"],
    ] {
        let (code, err) = run(cli().current_dir(d).args(&args).arg("thesis"));
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(
            err.contains("thesis") && err.contains("chapter1.tex") && err.contains("--force"),
            "{err}"
        );
        assert_eq!(snapshot(d), before, "{args:?} changed the folder");
    }
    // --force writes beside the user's files and keeps them.
    cli()
        .current_dir(d)
        .args(["integrate", "normal_map.png", "-o", "thesis", "--force"])
        .assert()
        .success();
    assert_eq!(
        std::fs::read(d.join("thesis/chapter1.tex")).unwrap(),
        b"\\chapter{One}"
    );
    assert!(d.join("thesis/depth.exr").is_file());
    // Still not ours: without --force it is refused again.
    let (code, err) =
        run(cli()
            .current_dir(d)
            .args(["integrate", "normal_map.png", "-o", "thesis"]));
    assert_eq!(code, 2, "{err}");
}

#[test]
fn an_output_that_is_contains_or_lies_in_an_input_is_refused() {
    let (tmp, before) = user_folder();
    let d = tmp.path();
    for (out, words) in [
        (".", "contains the input"),
        ("scan", "is the input"),
        ("scan/results", "lies inside the input"),
    ] {
        let (code, err) = run(cli().current_dir(d).args(["ps", "scan", "-o", out]));
        assert_eq!(code, 2, "-o {out}: {err}");
        assert!(
            err.contains(words) && err.contains("scan"),
            "-o {out}: {err}"
        );
        assert_eq!(snapshot(d), before, "-o {out} changed the folder");
    }
    // `ps data/scan -o data`, the issue's case, with --force too.
    let data = tempfile::tempdir().unwrap();
    render_to(&data.path().join("scan"), &[]);
    let before = snapshot(data.path());
    let (code, err) = run(cli()
        .arg("ps")
        .arg(data.path().join("scan"))
        .arg("-o")
        .arg(data.path())
        .arg("--force"));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("contains the input"), "{err}");
    assert_eq!(snapshot(data.path()), before);
    // Symbolic links resolve: an output reached through a link to the input.
    std::os::unix::fs::symlink(data.path().join("scan"), d.join("link")).unwrap();
    let (code, err) = run(cli()
        .current_dir(d)
        .arg("ps")
        .arg(data.path().join("scan"))
        .args(["-o", "link/out"]));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("lies inside the input"), "{err}");
    assert_eq!(snapshot(data.path()), before);
}

#[test]
fn an_empty_folder_of_the_users_receives_the_result_and_stays() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let (tmp, _) = user_folder();
    let d = tmp.path();
    let out = d.join("out");
    std::fs::create_dir_all(out.join("scan")).unwrap();
    std::fs::set_permissions(out.join("scan"), std::fs::Permissions::from_mode(0o750)).unwrap();
    let ino = std::fs::metadata(out.join("scan")).unwrap().ino();
    ps_ok(&d.join("scan"), &out);
    let m = std::fs::metadata(out.join("scan")).unwrap();
    // The same folder (it used to be replaced by the staging folder), its
    // mode kept, the result inside.
    assert_eq!(m.ino(), ino);
    assert_eq!(m.permissions().mode() & 0o777, 0o750);
    assert!(out.join("scan/summary.json").is_file());
    assert!(out.join("scan/normals.png").is_file());
    // A second run treats it as the earlier result of ours that it now is,
    // and the new result keeps the folder's mode.
    ps_ok(&d.join("scan"), &out);
    assert!(out.join("scan/summary.json").is_file());
    let m = std::fs::metadata(out.join("scan")).unwrap();
    assert_eq!(m.permissions().mode() & 0o777, 0o750);
    // An empty folder holding a `.photoform` that is no manifest of ours is
    // not taken: the dataset fails naming the file, which stays.
    let other = d.join("out2");
    std::fs::create_dir_all(other.join("scan")).unwrap();
    std::fs::write(other.join("scan/.photoform"), b"my own notes").unwrap();
    let (code, err) = run(cli().arg("ps").arg(d.join("scan")).arg("-o").arg(&other));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(".photoform") && err.contains("not a manifest"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(other.join("scan/.photoform")).unwrap(),
        b"my own notes"
    );
    assert_eq!(std::fs::read_dir(other.join("scan")).unwrap().count(), 1);
}

#[test]
fn a_result_folder_holding_user_files_is_never_deleted() {
    let (tmp, _) = user_folder();
    let d = tmp.path();
    let out = d.join("out");
    std::fs::create_dir_all(out.join("scan")).unwrap();
    std::fs::write(out.join("scan/my_own.txt"), b"keep me").unwrap();
    let before = snapshot(&out);
    let (code, err) = run(cli().arg("ps").arg(d.join("scan")).arg("-o").arg(&out));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("my_own.txt") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(snapshot(&out), before);
    // With --force the results go beside the user's file.
    cli()
        .arg("ps")
        .arg(d.join("scan"))
        .arg("-o")
        .arg(&out)
        .args(["--force", "-q"])
        .assert()
        .success();
    assert_eq!(
        std::fs::read(out.join("scan/my_own.txt")).unwrap(),
        b"keep me"
    );
    assert!(out.join("scan/summary.json").is_file());
    // A folder of the user's where the result has a file (`albedo.png/`)
    // is never replaced and nothing is merged: the run says so (it used
    // to skip that file silently).
    std::fs::remove_file(out.join("scan/albedo.png")).unwrap();
    std::fs::create_dir(out.join("scan/albedo.png")).unwrap();
    std::fs::write(out.join("scan/albedo.png/mine.txt"), b"mine").unwrap();
    std::fs::write(out.join("scan/summary.json"), b"earlier").unwrap();
    let before = snapshot(&out.join("scan"));
    let (code, err) = run(cli()
        .arg("ps")
        .arg(d.join("scan"))
        .arg("-o")
        .arg(&out)
        .arg("--force"));
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("albedo.png") && err.contains("nothing was merged"),
        "{err}"
    );
    assert!(
        snapshot(&out.join("scan")) == before,
        "the result folder changed"
    );
}

#[test]
fn a_gallery_of_the_users_is_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("scan"), &[]);
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("index.html"), b"my page").unwrap();
    let (code, err) = run(cli().arg("ps").arg(d.join("scan")).arg("-o").arg(&out));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("index.html") && err.contains("--force"),
        "{err}"
    );
    assert!(!out.join("scan").exists(), "no result before the refusal");
    assert_eq!(std::fs::read(out.join("index.html")).unwrap(), b"my page");
    // --force replaces it with the gallery.
    cli()
        .arg("ps")
        .arg(d.join("scan"))
        .arg("-o")
        .arg(&out)
        .args(["--force", "-q"])
        .assert()
        .success();
    assert!(out.join("scan/summary.json").is_file());
    assert_ne!(std::fs::read(out.join("index.html")).unwrap(), b"my page");
    // Our gallery's place taken by a folder of the user's (even empty): it is
    // never removed, --force or not, and the run stops before any work.
    std::fs::remove_file(out.join("index.html")).unwrap();
    std::fs::create_dir(out.join("index.html")).unwrap();
    let before = snapshot(&out);
    for force in [false, true] {
        let mut c = cli();
        c.arg("ps").arg(d.join("scan")).arg("-o").arg(&out);
        if force {
            c.arg("--force");
        }
        let (code, err) = run(&mut c);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("is a folder photoform did not write"), "{err}");
        assert!(out.join("index.html").is_dir());
        assert!(snapshot(&out) == before, "the output folder changed");
    }
}

#[test]
fn our_own_result_is_replaced_and_nothing_is_left_over() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("scan"), &[]);
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("readme.txt"), b"the user's").unwrap();
    for method in ["least-squares", "threshold"] {
        cli()
            .arg("ps")
            .arg(d.join("scan"))
            .arg("-o")
            .arg(&out)
            .args(["--method", method, "-q"])
            .assert()
            .success();
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("scan/summary.json")).unwrap())
                .unwrap();
        assert_eq!(s["method"], method);
    }
    // The collection folder's other entries are untouched; no staging left.
    assert_eq!(
        std::fs::read(out.join("readme.txt")).unwrap(),
        b"the user's"
    );
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.starts_with(".photoform-")),
        "{names:?}"
    );
    // A render replaced by a smaller one loses its extra images, so the
    // folder is a valid dataset again.
    render_to(&d.join("r"), &["--lights", "12"]);
    render_to(&d.join("r"), &["--lights", "4"]);
    assert!(!d.join("r/006.png").exists() && d.join("r/005.png").exists());
    cli()
        .arg("ps")
        .arg(d.join("r"))
        .arg("-o")
        .arg(d.join("out2"))
        .arg("-q")
        .assert()
        .success();
}

#[test]
fn a_failed_run_leaves_no_folder_it_created() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let out = tmp.path().join("new/deeper/out");
    let (code, _) = run(cli().arg("ps").arg(&empty).arg("-o").arg(&out).arg("-q"));
    assert_eq!(code, 1);
    assert!(
        !tmp.path().join("new").exists(),
        "created folders left behind"
    );
}

#[test]
fn stale_staging_folders_of_ours_are_removed() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("scan"), &[]);
    let out = d.join("out");
    // A staging folder of a process that no longer exists (pid above pid_max).
    let stale = out.join(".photoform-staging-4294967000-abc");
    std::fs::create_dir_all(&stale).unwrap();
    std::fs::write(stale.join("albedo.png"), b"half").unwrap();
    // Ours: it holds the owner file, which nobody holds locked.
    std::fs::write(stale.join(".photoform-staging-owner"), b"").unwrap();
    // The user's, merely named like ours (no owner file).
    let users = out.join(".photoform-staging-99999-abc");
    std::fs::create_dir_all(&users).unwrap();
    std::fs::write(users.join("data.txt"), b"mine").unwrap();
    // Ours and in use by a live run (in another PID namespace or on another
    // host the process id says nothing): its owner file is locked.
    let live = out.join(".photoform-staging-4294967001-xyz");
    std::fs::create_dir_all(&live).unwrap();
    let owner = std::fs::File::create(live.join(".photoform-staging-owner")).unwrap();
    owner.lock().unwrap();
    std::fs::write(live.join("albedo.png"), b"in progress").unwrap();
    // A staging-named folder whose owner entry is a pipe: skipped (opening
    // it would wait forever).
    let piped = out.join(".photoform-staging-4294967003-p");
    std::fs::create_dir_all(&piped).unwrap();
    assert!(
        std::process::Command::new("mkfifo")
            .arg(piped.join(".photoform-staging-owner"))
            .status()
            .unwrap()
            .success()
    );
    // A replaced result whose manifest is not ours: the user's folder.
    let old = out.join(".photoform-old-4294967002-0");
    std::fs::create_dir_all(&old).unwrap();
    std::fs::write(old.join("notes.txt"), b"mine too").unwrap();
    ps_ok(&d.join("scan"), &out);
    assert!(!stale.exists(), "stale staging folder kept");
    assert_eq!(std::fs::read(users.join("data.txt")).unwrap(), b"mine");
    assert_eq!(
        std::fs::read(live.join("albedo.png")).unwrap(),
        b"in progress"
    );
    assert_eq!(std::fs::read(old.join("notes.txt")).unwrap(), b"mine too");
    drop(owner);
}

#[test]
fn a_manifest_naming_paths_outside_its_folder_is_not_trusted() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("scan"), &[]);
    let out = d.join("out");
    ps_ok(&d.join("scan"), &out);
    let victim = d.join("victim.txt");
    std::fs::write(&victim, b"keep me").unwrap();
    let m = out.join("scan/.photoform");
    let mut j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&m).unwrap()).unwrap();
    for e in ["../../victim.txt", victim.to_str().unwrap(), ".."] {
        j["entries"].as_array_mut().unwrap().push(e.into());
    }
    std::fs::write(&m, serde_json::to_string(&j).unwrap()).unwrap();
    let (code, err) = run(cli()
        .arg("ps")
        .arg(d.join("scan"))
        .arg("-o")
        .arg(&out)
        .arg("-q"));
    // The altered folder is not taken for ours: refused, nothing deleted.
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(".photoform is not a manifest photoform can read"),
        "{err}"
    );
    assert_eq!(std::fs::read(&victim).unwrap(), b"keep me");
    assert!(out.join("scan/summary.json").is_file());
}

#[test]
fn inputs_named_like_our_own_files_get_other_names() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("index.html"), &[]);
    render_to(&d.join(".photoform-old-99999-0"), &[]);
    let out = d.join("out");
    cli()
        .arg("ps")
        .arg(d.join("index.html"))
        .arg(d.join(".photoform-old-99999-0"))
        .arg("-o")
        .arg(&out)
        .arg("-q")
        .assert()
        .success();
    assert!(out.join("_index.html").is_dir());
    assert!(out.join("index.html").is_file(), "the gallery");
    let kept = out.join("_.photoform-old-99999-0");
    assert!(kept.is_dir());
    // A second run replaces that result (it is ours, not taken for a stale
    // folder): the altered summary is rewritten.
    std::fs::write(kept.join("summary.json"), b"old").unwrap();
    ps_ok(&d.join(".photoform-old-99999-0"), &out);
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(kept.join("summary.json")).unwrap()).unwrap();
    assert!(j["pixels_solved"].as_u64().unwrap() > 0);
    assert!(out.join("_index.html/summary.json").is_file());
}

/// Renders a dataset big enough that `ps` on it takes a while.
fn slow_dataset(dir: &Path) {
    cli()
        .args([
            "render", "--shape", "bumps", "--size", "900", "--lights", "24", "-o",
        ])
        .arg(dir)
        .assert()
        .success();
}

/// Waits until `cond` holds (or fails after 60 s).
fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < Duration::from_secs(60), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn staging_in(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.flatten().any(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(".photoform-staging-")
        })
    })
}

#[test]
fn interrupts_keep_finished_datasets_and_remove_the_one_in_progress() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("small"), &[]);
    slow_dataset(&d.join("big"));
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let out = d.join(format!("out-{signal}"));
        let mut child = std::process::Command::new(bin())
            .arg("ps")
            .arg(d.join("small"))
            .arg(d.join("big"))
            .arg(d.join("small"))
            .args(["--integrate", "masked", "-q", "-o"])
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        wait_for("the first dataset", || {
            out.join("small/summary.json").is_file()
        });
        wait_for("the second dataset's staging", || staging_in(&out));
        let first = snapshot(&out.join("small"));
        std::process::Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(child.id().to_string())
            .status()
            .unwrap();
        let status = child.wait().unwrap();
        let mut err = String::new();
        std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
        assert_eq!(status.code(), Some(code), "SIG{signal}: {err}");
        assert!(err.contains("interrupted"), "{err}");
        assert_eq!(
            snapshot(&out.join("small")),
            first,
            "finished dataset changed"
        );
        assert!(!out.join("big").exists() && !out.join("small-2").exists());
        assert!(!staging_in(&out), "staging folder left behind");
        let tmp_files: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect();
        assert!(tmp_files.is_empty(), "{tmp_files:?}");
    }
}

#[test]
fn a_second_run_on_the_same_output_is_refused_while_the_first_works() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    slow_dataset(&d.join("big"));
    render_to(&d.join("small"), &[]);
    let out = d.join("out");
    let mut first = std::process::Command::new(bin())
        .arg("ps")
        .arg(d.join("big"))
        .args(["--integrate", "masked", "-q", "-o"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for("the first run's staging", || staging_in(&out));
    let (code, err) = run(cli().arg("ps").arg(d.join("small")).arg("-o").arg(&out));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("in use by another photoform run"), "{err}");
    assert!(first.wait().unwrap().success());
    assert!(out.join("big/summary.json").is_file() && !out.join("small").exists());
    // Once the first run is done the second goes through.
    ps_ok(&d.join("small"), &out);
}

#[test]
fn inputs_with_the_same_name_never_share_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (sub, v) in [("a", "0.2"), ("b", "0.8")] {
        render_to(&d.join(sub).join("scan"), &["--albedo", v]);
    }
    // An RGB image per folder, different content, the same name.
    for (sub, rgb) in [("a", "0.9,0.2,0.1"), ("b", "0.1,0.3,0.9")] {
        render_to(&d.join(sub).join("c"), &["--albedo", rgb, "--lights", "3"]);
        std::fs::copy(d.join(sub).join("c/001.png"), d.join(sub).join("x.png")).unwrap();
    }
    let (a, b) = (d.join("a/x.png"), d.join("b/x.png"));
    cli()
        .args(["colour", "convert"])
        .arg(&a)
        .arg(&b)
        .args(["--to", "hsv", "--no-sheet", "-q", "-o"])
        .arg(d.join("hsv"))
        .assert()
        .success();
    let h1 = std::fs::read(d.join("hsv/x_hsv.png")).unwrap();
    let h2 = std::fs::read(d.join("hsv/x-2_hsv.png")).unwrap();
    assert_ne!(h1, h2);
    cli()
        .args(["constancy", "correct"])
        .arg(&a)
        .arg(&b)
        .args(["-q", "-o"])
        .arg(d.join("cc"))
        .assert()
        .success();
    assert!(d.join("cc/x_corrected.png").is_file() && d.join("cc/x-2_corrected.png").is_file());
    cli()
        .args(["intrinsic", "decompose"])
        .arg(&a)
        .arg(&b)
        .args(["-q", "-o"])
        .arg(d.join("ii"))
        .assert()
        .success();
    assert!(d.join("ii/x_albedo.exr").is_file() && d.join("ii/x-2_albedo.exr").is_file());
    cli()
        .arg("ps")
        .arg(d.join("a/scan"))
        .arg(d.join("b/scan"))
        .args(["-q", "-o"])
        .arg(d.join("ps"))
        .assert()
        .success();
    let s = |n: &str| -> serde_json::Value {
        serde_json::from_str(
            &std::fs::read_to_string(d.join("ps").join(n).join("summary.json")).unwrap(),
        )
        .unwrap()
    };
    assert_eq!(s("scan")["albedo_scale"].as_f64().unwrap().round(), 0.0);
    assert_eq!(s("scan-2")["albedo_scale"].as_f64().unwrap().round(), 1.0);
}

/// An input given twice (by another path, as a shell glob and a name can
/// overlap) is processed once, with a note; a different input of the same
/// name still gets its own `-2` outputs.
#[test]
fn an_input_given_twice_is_processed_once() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(
        &d.join("a/scan"),
        &["--albedo", "0.9,0.2,0.1", "--lights", "4"],
    );
    render_to(&d.join("b/scan"), &["--lights", "4"]);
    let again = d.join("a/../a/scan");
    let out = cli()
        .arg("ps")
        .arg(d.join("a/scan"))
        .arg(&again)
        .arg(d.join("b/scan"))
        .args(["-q", "-o"])
        .arg(d.join("ps"))
        .assert()
        .success();
    let err = String::from_utf8_lossy(&out.get_output().stderr).into_owned();
    assert!(
        err.contains("given again: processed once") && err.contains("a/../a/scan"),
        "{err}"
    );
    let mut made: Vec<String> = std::fs::read_dir(d.join("ps"))
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| !n.starts_with('.'))
        .collect();
    made.sort();
    assert_eq!(made, ["index.html", "scan", "scan-2"]);
    let img = d.join("a/scan/001.png");
    cli()
        .args(["colour", "convert", "--to", "hsv", "--no-sheet"])
        .arg(&img)
        .arg(&img)
        .args(["-q", "-o"])
        .arg(d.join("hsv"))
        .assert()
        .success();
    assert!(d.join("hsv/001_hsv.png").is_file() && !d.join("hsv/001-2_hsv.png").exists());
}

#[test]
fn single_output_files_are_replaced_only_with_force() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("c"), &["--albedo", "0.5,0.6,0.7", "--lights", "3"]);
    let albedo = d.join("c/001.png");
    let shading = d.join("c/mask.png");
    std::fs::write(d.join("mine.png"), b"the user's picture").unwrap();
    let compose = |out: &Path, force: bool| {
        let mut c = cli();
        c.args(["intrinsic", "compose", "--albedo"])
            .arg(&albedo)
            .arg("--shading")
            .arg(&shading)
            .arg("-o")
            .arg(out);
        if force {
            c.arg("--force");
        }
        run(&mut c)
    };
    let (code, err) = compose(&d.join("mine.png"), false);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("mine.png") && err.contains("--force"), "{err}");
    assert_eq!(
        std::fs::read(d.join("mine.png")).unwrap(),
        b"the user's picture"
    );
    let (code, err) = compose(&albedo, true);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is also an input"), "{err}");
    let (code, err) = compose(&d.join("mine.png"), true);
    assert_eq!(code, 0, "{err}");
    assert_ne!(
        std::fs::read(d.join("mine.png")).unwrap(),
        b"the user's picture"
    );
    // No staging folder or temporary file beside it.
    let names: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

#[test]
fn single_output_files_never_replace_inputs_special_files_or_each_other() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // A generic constancy dataset of two images.
    let ds = d.join("set");
    std::fs::create_dir(&ds).unwrap();
    for (k, name) in ["a.png", "b.png"].iter().enumerate() {
        image::RgbImage::from_fn(24, 24, |x, y| {
            image::Rgb([(40 + x * 5) as u8, (50 + y * 4) as u8, (60 + 20 * k) as u8])
        })
        .save(ds.join(name))
        .unwrap();
    }
    std::fs::write(
        ds.join("illuminants.csv"),
        "file,r,g,b\na.png,0.5,0.375,0.25\nb.png,1,1,1\n",
    )
    .unwrap();
    let before = snapshot(&ds);
    let evaluate = |json: &Path| {
        run(cli()
            .args(["constancy", "evaluate"])
            .arg(&ds)
            .arg("--json")
            .arg(json)
            .arg("--force"))
    };
    // An input file, or a new file inside an input folder: refused, --force or not.
    for target in [
        ds.join("a.png"),
        ds.join("illuminants.csv"),
        ds.join("new.json"),
    ] {
        let (code, err) = evaluate(&target);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("input"), "{err}");
    }
    assert_eq!(snapshot(&ds), before);
    // A symbolic link or a pipe is not replaced by a regular file.
    let real = d.join("real.json");
    std::fs::write(&real, b"{}").unwrap();
    let link = d.join("link.json");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let (code, err) = evaluate(&link);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not a regular file"), "{err}");
    assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
    assert_eq!(std::fs::read(&real).unwrap(), b"{}");
    let fifo = d.join("fifo.json");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let (code, err) = evaluate(&fifo);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not a regular file"), "{err}");
    assert!(!fifo.symlink_metadata().unwrap().file_type().is_file());
    // Two outputs of one command at one path.
    let same = d.join("same.out");
    let (code, err) = run(cli()
        .args(["constancy", "train"])
        .arg(&ds)
        .arg("-o")
        .arg(&same)
        .args(["--folds", "2", "--report"])
        .arg(&same));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("same place"), "{err}");
    assert!(!same.exists());
    // ps: an output folder holding the lights file given with --lights.
    render_to(&d.join("scan"), &[]);
    let lights_dir = d.join("L");
    std::fs::create_dir(&lights_dir).unwrap();
    std::fs::copy(d.join("scan/lights.txt"), lights_dir.join("index.html")).unwrap();
    let (code, err) = run(cli()
        .arg("ps")
        .arg(d.join("scan"))
        .arg("--lights")
        .arg(lights_dir.join("index.html"))
        .arg("-o")
        .arg(&lights_dir)
        .arg("--force"));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("input"), "{err}");
    assert_eq!(
        std::fs::read(lights_dir.join("index.html")).unwrap(),
        std::fs::read(d.join("scan/lights.txt")).unwrap()
    );
}

#[test]
fn an_output_that_cannot_be_written_is_fatal() {
    let tmp = tempfile::tempdir().unwrap();
    render_to(&tmp.path().join("scan"), &[]);
    let (code, err) = run(cli()
        .arg("ps")
        .arg(tmp.path().join("scan"))
        .args(["-o", "/dev/null/out"]));
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("/dev/null"), "{err}");
}

#[test]
fn outputs_and_no_mesh_choose_the_files() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("scan"), &[]);
    cli()
        .arg("ps")
        .arg(d.join("scan"))
        .args(["--no-mesh", "-q", "-o"])
        .arg(d.join("a"))
        .assert()
        .success();
    assert!(!d.join("a/scan/mesh.obj").exists() && !d.join("a/scan/mesh.ply").exists());
    assert!(d.join("a/scan/depth.exr").is_file());
    cli()
        .arg("ps")
        .arg(d.join("scan"))
        .args(["--outputs", "normals-exr,mesh-ply", "-q", "-o"])
        .arg(d.join("b"))
        .assert()
        .success();
    let mut files: Vec<String> = std::fs::read_dir(d.join("b/scan"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    files.sort();
    assert_eq!(files, ["mesh.ply", "normals.exr", "summary.json"]);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("b/scan/summary.json")).unwrap())
            .unwrap();
    assert_eq!(
        s["outputs"],
        serde_json::json!(["normals.exr", "mesh.ply", "summary.json"])
    );
    let (code, err) = run(cli()
        .arg("ps")
        .arg(d.join("scan"))
        .args(["--outputs", "albedo,pointcloud", "-o"])
        .arg(d.join("c")));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("pointcloud") && err.contains("mesh-ply"),
        "{err}"
    );
    assert!(!d.join("c").exists());
}

#[test]
fn large_meshes_are_written_only_when_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // A full-frame normal map of 1.1 million pixels.
    cli()
        .args([
            "render",
            "--shape",
            "bumps",
            "--size",
            "1100x1000",
            "--lights",
            "3",
            "-o",
        ])
        .arg(d.join("r"))
        .assert()
        .success();
    let nm = d.join("r/normals_gt.png");
    let out = cli()
        .arg("integrate")
        .arg(&nm)
        .args(["--method", "poisson", "-o"])
        .arg(d.join("i"))
        .assert()
        .success();
    let stdout = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    assert!(stdout.contains("meshes not written"), "{stdout}");
    assert!(!d.join("i/mesh.obj").exists() && d.join("i/depth.exr").is_file());
    cli()
        .arg("integrate")
        .arg(&nm)
        .args(["--method", "poisson", "--outputs", "depth,mesh-ply", "-o"])
        .arg(d.join("j"))
        .assert()
        .success();
    assert!(d.join("j/mesh.ply").is_file() && !d.join("j/mesh.obj").exists());
}

#[test]
fn an_unreadable_earlier_summary_does_not_stop_later_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    render_to(&d.join("one"), &[]);
    render_to(&d.join("two"), &[]);
    let out = d.join("out");
    let ps = |name: &str| {
        run(cli()
            .arg("ps")
            .arg(d.join(name))
            .arg("-o")
            .arg(&out)
            .arg("-q"))
    };
    assert_eq!(ps("one").0, 0);
    std::fs::write(out.join("one/summary.json"), b"{garbage").unwrap();
    let (code, err) = ps("two");
    assert_eq!(code, 0, "{err}");
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("one/summary.json does not read"), "{html}");
    assert!(html.contains("id=\"two\""), "{html}");
}
