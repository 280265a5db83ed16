//! docs/performance.md's last-run table is `dtp-bench --render` of the run
//! kept beside it (docs/bench.json): the page's figures come from the
//! bench's output, not from hand.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::path::PathBuf;

#[test]
fn the_last_run_table_is_the_rendered_bench_json() {
    let docs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs");
    let page = std::fs::read_to_string(docs.join("performance.md")).unwrap();
    let begin = "<!-- generated: dtp-bench --render docs/bench.json -->\n";
    let end = "<!-- end generated -->";
    let from = page.find(begin).expect("the generated section's start") + begin.len();
    let to = from + page[from..].find(end).expect("the generated section's end");
    let want = dtp_bench::render(&docs.join("bench.json")).unwrap();
    assert!(
        page[from..to] == want,
        "docs/performance.md's last-run table differs from docs/bench.json: regenerate it with `dtp-bench --render docs/bench.json`"
    );
}
