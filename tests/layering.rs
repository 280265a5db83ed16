//! The crate edges follow the layers of docs/architecture.md: shared
//! vocabulary ← cores and their machines ← parameters and the runtime ←
//! transports ← tools ← the `dtp` command. Arrows point down only; the
//! four components do not depend on each other; a deployed peer
//! (`dtp-peer`) links no plotting, TOML, benchmark or scenario code.

use std::process::Command;

/// Each workspace crate's layer; a crate may depend only on crates of a
/// lower layer (dev-dependencies aside: a test may use anything).
const LAYERS: [(&str, u8); 14] = [
    ("dtp-interfaces", 0),
    ("dtp-robot", 0),
    ("dtp-planner", 1),
    ("dtp-selector", 1),
    ("dtp-controller", 1),
    ("dtp-sim", 1),
    ("dtp-params", 2),
    ("dtp-runtime", 2),
    ("dtp-peer", 3),
    ("dtp-scenario", 3),
    ("dtp-record", 4),
    ("dtp", 5),
    ("dtp-bench", 6),
    ("dtp-system-tests", 7),
];

fn cargo(args: &[&str]) -> String {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("run cargo");
    assert!(
        out.status.success(),
        "cargo {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

fn layer(name: &str) -> Option<u8> {
    LAYERS.iter().find(|(n, _)| *n == name).map(|(_, l)| *l)
}

#[test]
fn every_edge_points_down_a_layer() {
    let meta: serde_json::Value = serde_json::from_str(&cargo(&[
        "metadata",
        "--format-version",
        "1",
        "--no-deps",
        "--offline",
    ]))
    .expect("cargo metadata json");
    let packages = meta["packages"].as_array().expect("packages");
    let mut bad = Vec::new();
    let mut edges = 0;
    for p in packages {
        let name = p["name"].as_str().expect("name");
        let Some(from) = layer(name) else {
            bad.push(format!("{name}: not in LAYERS"));
            continue;
        };
        for d in p["dependencies"].as_array().expect("dependencies") {
            let dep = d["name"].as_str().expect("dependency name");
            let (Some(to), true) = (layer(dep), d["kind"].is_null()) else {
                continue; // not ours, or a dev/build dependency
            };
            edges += 1;
            if to >= from {
                bad.push(format!("{name} (layer {from}) -> {dep} (layer {to})"));
            }
        }
    }
    assert!(
        edges >= 20,
        "only {edges} edges between dtp crates: metadata changed?"
    );
    assert!(
        bad.is_empty(),
        "edges against the layering:\n{}",
        bad.join("\n")
    );
}

#[test]
fn a_deployed_peer_links_no_plotting_toml_benchmarks_or_scenarios() {
    let tree = cargo(&[
        "tree",
        "-p",
        "dtp-peer",
        "-e",
        "normal",
        "--prefix",
        "none",
        "--offline",
    ]);
    let crates: Vec<&str> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(
        crates.contains(&"zenoh") && crates.contains(&"dtp-runtime"),
        "{tree}"
    );
    for banned in [
        "plotters",
        "toml",
        "criterion",
        "dtp-scenario",
        "dtp-record",
        "mcap",
        "foxglove",
    ] {
        assert!(!crates.contains(&banned), "dtp-peer links {banned}");
    }
}
