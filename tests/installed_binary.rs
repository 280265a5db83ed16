//! `cargo install --path components/cli` gives a `dtp` that works outside the
//! repository: tests/run_all.sh installs it into `target/dtp-install`; here
//! it is copied to a temporary directory and run from another one in a
//! mount namespace where the repository's URDF, deploy files, Rust sources
//! and build outputs are hidden (tmpfs mounted over them), so nothing can be
//! found through the source tree. The Python simulator stays installed in
//! `.venv` (editable, as tests/run_all.sh makes it) with the protocol file
//! it loads.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

#[test]
fn the_installed_binary_runs_without_the_source_tree() {
    let root = repo();
    let installed = root.join("target/dtp-install/bin/dtp");
    assert!(
        installed.exists(),
        "{} not found: tests/run_all.sh runs `cargo install --path components/cli --root target/dtp-install`",
        installed.display()
    );
    let tmp = std::env::temp_dir().join(format!("dtp-installed-{}", std::process::id()));
    let bin = tmp.join("bin");
    let work = tmp.join("work");
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::create_dir_all(&work).unwrap();
    std::fs::copy(&installed, bin.join("dtp")).unwrap();
    let python = root.join(".venv/bin/python");
    let hidden = [
        "urdf",
        "deploy",
        "target",
        "components/cli",
        "components/robot",
        "components/scenario",
        "components/peer",
        "components/planner",
    ];
    let mut script = String::from("set -e\n");
    for h in hidden {
        script += &format!("mount -t tmpfs none '{}'\n", root.join(h).display());
    }
    script += &format!(
        "cd '{work}'\n\
         test ! -e '{root}/urdf/dtp_arm6.urdf'\n\
         echo '{{\"q\":[0,-1.4,2,-2.17,-1.57,0]}}' | '{dtp}' robot > robot.json\n\
         '{dtp}' scenario interrupted --no-plots --quiet --out sc > sc.json\n\
         '{dtp}' up --until 1 --no-plots --quiet --out up > up.json\n\
         '{dtp}' up --until 1 --no-plots --quiet --sim python --python '{py}' --out py > py.json\n",
        work = work.display(),
        root = root.display(),
        dtp = bin.join("dtp").display(),
        py = python.display(),
    );
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .output()
        .expect("unshare (root, util-linux)");
    assert!(
        out.status.success(),
        "the installed dtp failed outside the repository:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = |f: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(work.join(f)).unwrap())
            .unwrap_or_else(|e| panic!("{f}: {e}"))
    };
    assert_eq!(json("robot.json")["qdd"].as_array().map(Vec::len), Some(6));
    assert_eq!(json("sc.json")["reached"], serde_json::json!(true));
    for f in ["up.json", "py.json"] {
        let s = json(f);
        assert!(s["selector_ticks"].as_u64().unwrap() > 300, "{f}: {s}");
        assert!(s["mpc_runs"].as_u64().unwrap() >= 5, "{f}: {s}");
    }
    // Each run is self-contained: its parameters and URDF beside its outputs.
    assert!(work.join("up/robot.urdf").exists() && work.join("up/params.json").exists());
    let _ = std::fs::remove_dir_all(&tmp);
}
