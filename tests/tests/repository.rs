//! The repository speaks to its users: no file labels text by the work period it was written
//! in, cites the number of a tracker entry, or names a directory of one particular machine (a
//! home directory, a workspace checkout, a virtualenv). Figures and notes say what was
//! measured, with date, commit and machine, instead.

use std::path::{Path, PathBuf};

/// Every text file of the repository (`git ls-files`, tracked and untracked but not ignored);
/// none when git is unavailable (a source tarball), which the test reports.
fn repository_files(root: &Path) -> Option<Vec<PathBuf>> {
    let out = std::process::Command::new("git")
        .args(["ls-files", "--cached", "--others", "--exclude-standard"])
        .current_dir(root)
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    let list = String::from_utf8_lossy(&out.stdout);
    Some(list.lines().map(|l| root.join(l)).collect())
}

/// What a line must not say, as (what, test).
fn offences(line: &str) -> Vec<&'static str> {
    let lower = line.to_ascii_lowercase();
    let words: Vec<&str> = lower
        .split(|c: char| !c.is_ascii_alphanumeric() && c != '#' && c != '/' && c != '-')
        .filter(|w| !w.is_empty())
        .collect();
    let mut found = Vec::new();
    for pair in words.windows(2) {
        let numbered = pair[1]
            .trim_start_matches('#')
            .starts_with(|c: char| c.is_ascii_digit());
        if numbered && matches!(pair[0], "session" | "sessions") {
            found.push("a work-period label (session N)");
        }
        if numbered && matches!(pair[0], "issue" | "issues") {
            found.push("an issue number");
        }
    }
    // Machine-local directories, spelled from their names so this file does not name them.
    let local = ["work", "home", "root"].map(|d| format!("/{d}/"));
    let venv = format!("venv-{}", "torch");
    for path in local.iter().chain([&venv]) {
        if lower.contains(path.as_str()) {
            found.push("a machine-local path");
        }
    }
    found
}

#[test]
fn no_file_names_a_work_period_an_issue_or_a_local_path() {
    let root = e2e_tests::workspace();
    let Some(files) = repository_files(&root) else {
        eprintln!("git is not available: repository text not checked");
        return;
    };
    assert!(files.len() > 50, "only {} files listed", files.len());
    let mut problems = Vec::new();
    for f in files {
        // Binary files (images) and this file, which names what it looks for.
        let Ok(text) = std::fs::read_to_string(&f) else {
            continue;
        };
        if f.ends_with("tests/tests/repository.rs") {
            continue;
        }
        for (i, line) in text.lines().enumerate() {
            for what in offences(line) {
                problems.push(format!("{}:{}: {what}: {line}", f.display(), i + 1));
            }
        }
    }
    assert!(problems.is_empty(), "\n{}", problems.join("\n"));
}

#[test]
fn the_checker_sees_what_it_looks_for() {
    assert_eq!(offences("measured in session 8 (2026-12-14)").len(), 1);
    assert_eq!(offences("see Issue #6 and issue 12").len(), 2);
    let local_python = format!("/{}/venv-{}/bin/python bench.py", "work", "torch");
    assert_eq!(offences(&local_python).len(), 2);
    assert!(offences("sessions of training; the issue is open").is_empty());
    assert!(offences("iceoryx2 root /tmp/iceoryx2/activevln/").is_empty());
}
